"""The demo path (make demo at N = 10 for 2 s) and the refusals of bad input (exit status 2)."""

import json
import shutil
import subprocess

import pytest
import yaml

from graph_fixtures import PY, ROOT, SPAWN, gains_for, node_env, spawn_in_process, synthesized_gains

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]


def _spawn(*args, timeout=120):
    return subprocess.run([PY, str(SPAWN), *map(str, args)], cwd=ROOT, env=node_env(), capture_output=True,
                          text=True, timeout=timeout)


def test_demo_path_n10_2s(tmp_path, domain_id):
    out = tmp_path / "demo"
    r = _spawn("--n", 10, "--duration", 2, "--mode", "lockstep", "--out", out, "--gains", synthesized_gains(10),
               "--domain-id", domain_id)
    assert r.returncode == 0, r.stderr
    assert f"export ROS_DOMAIN_ID={domain_id}" in r.stdout and "export FASTRTPS_DEFAULT_PROFILES_FILE=" in r.stdout
    assert "summary: N=10 lockstep process-per-segment: 200 steps" in r.stdout
    assert "tip settling" in r.stdout and "deviation from offline" in r.stdout
    for f in ("bag/metadata.yaml", "bag/bag_0.mcap", "response.png", "summary.json", "run.npz", "fastdds.xml"):
        assert (out / f).is_file(), f
    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    # The default bag: the whole arm at every step 0..200 on one topic, no per-segment topic.
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    rec = json.loads((out / "recorder.json").read_text())
    assert counts["/arm/joint_states"] + rec["gaps"].get("/arm/joint_states", 0) == 201, (counts, rec["gaps"])
    assert not any("/segment_" in t for t in counts) and meta["message_count"] == sum(counts.values())
    assert (out / "response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The same --out is refused: nothing is overwritten.
    r2 = _spawn("--n", 10, "--duration", 2, "--out", out, "--gains", synthesized_gains(10), "--domain-id", domain_id)
    assert r2.returncode == 2 and "already holds a run" in r2.stderr


# The refusals below come from the gain checks, which run while the spawner holds its domain's
# lock: a leased domain keeps them off domain 0, which another module's spawner may hold just then.
def test_missing_gains_print_the_synthesis_command(tmp_path, capsys, domain_id):
    r = spawn_in_process(capsys, "--n", 11, "--gains", tmp_path / "none", "--out", tmp_path / "o",
                         "--domain-id", domain_id)
    assert r.returncode == 2
    assert "python -m synthesis" in r.stderr or "-m synthesis --n 11" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_bad_gain_set_is_refused_by_the_check_verb(tmp_path, capsys, domain_id):
    bad = tmp_path / "g"
    shutil.copytree(synthesized_gains(10), bad)
    f = bad / "segment_04.yaml"
    doc = yaml.safe_load(f.read_text())
    doc["/arm/segment_04"]["ros__parameters"]["k_w"][1] += 1.0
    f.write_text(yaml.safe_dump(doc))
    r = spawn_in_process(capsys, "--n", 10, "--gains", bad, "--out", tmp_path / "o", "--domain-id", domain_id)
    assert r.returncode == 2
    assert "segment_04.yaml" in r.stderr and "k_w[1]" in r.stderr


def test_wrong_model_is_refused(tmp_path, capsys, domain_id):
    r = spawn_in_process(capsys, "--n", 10, "--gains", synthesized_gains(10), "--E", 6000.0, "--out", tmp_path / "o",
                         "--skip-check", "--domain-id", domain_id)
    assert r.returncode == 2 and "model_hash" in r.stderr


def test_simulator_refuses_gains_of_another_model(tmp_path, domain_id):
    env = node_env({"ROS_DOMAIN_ID": str(domain_id)})
    r = subprocess.run([PY, "-m", "soft_arm.beam_simulator", "--ros-args", "-p", f"gains_dir:={gains_for(10)}",
                        "-p", "n_segments:=10", "-p", "E:=6000.0"], env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert "were made for model" in r.stderr


@pytest.mark.parametrize("edit,needle", [
    (lambda p: p.update(k_w=[0.0, float("nan"), 1.0]), "k_w[1]"),
    (lambda p: p.update(k_w=[0.5, -1.0, 0.0]), "segment 1 has no left neighbour"),
    (lambda p: p.update(segment_index=12), "segment_index"),
    (lambda p: p.pop("model_hash"), "model_hash"),
])
def test_segment_node_refuses_bad_parameters(tmp_path, edit, needle, domain_id):
    src = gains_for(10) / "segment_01.yaml"
    doc = yaml.safe_load(src.read_text())
    edit(doc["/arm/segment_01"]["ros__parameters"])
    f = tmp_path / "segment_01.yaml"
    f.write_text(yaml.safe_dump(doc))
    r = subprocess.run([PY, "-m", "soft_arm.segment_node", "--ros-args", "-r", "__node:=segment_01", "-r",
                        "__ns:=/arm", "--params-file", str(f)], env=node_env({"ROS_DOMAIN_ID": str(domain_id)}),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: ")


def test_segment_node_refuses_a_name_that_does_not_match_its_index(tmp_path, domain_id):
    r = subprocess.run([PY, "-m", "soft_arm.segment_node", "--ros-args", "-r", "__node:=segment_02", "-r",
                        "__ns:=/arm", "--params-file", str(gains_for(10) / "segment_01.yaml")],
                       env=node_env({"ROS_DOMAIN_ID": str(domain_id)}), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "segment_index" in r.stderr or "missing" in r.stderr
