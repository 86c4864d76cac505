"""The node graph on the Cosserat rod: lockstep equals ``python -m sim simulate --plant cosserat``.

The simulator node steps the same plant (``sim.plant.make_plant``) as the offline command, so a
lockstep run and the command with the same gains, initial shape and horizon agree to round-off
(<= 1e-9 relative), and the summary's offline replay runs on the rod too. A segment killed
mid-run on the rod: the fallback rows still settle it.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from graph_fixtures import ROOT, gains_for, node_env, spawned_arm

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]


def test_lockstep_on_the_rod_equals_sim_simulate(tmp_path, rod_compiled):
    n, T = 10, 2.0
    gains = gains_for(n)
    # a shear modulus that is not the default E/3: the simulator node's parameter, and the record
    flags = ["--plant", "cosserat", "--initial-condition", "tip-load", "--amplitude", "0.01", "--shear-modulus", "2500"]
    with spawned_arm(n=n, duration=T, gains_dir=gains, out_dir=tmp_path / "run",
                     extra_args=("--skip-check", "--no-bag", *flags)) as arm:
        rc = arm.wait(250)
    out, err = arm.output()
    assert rc == 0, err
    r = subprocess.run([sys.executable, "-m", "sim", "simulate", "--n", str(n), "--K", str(gains), "--T", str(T),
                        "--out", str(tmp_path / "off.npz"), *flags], cwd=ROOT, env=node_env(), capture_output=True,
                       text=True, timeout=200)
    assert r.returncode == 0, r.stderr
    z, off = np.load(arm.out_dir / "run.npz"), np.load(tmp_path / "off.npz")
    assert '"kind": "cosserat"' in str(z["plant"]) and '"kind": "cosserat"' in str(off["plant"])
    assert json.loads(str(z["plant"]))["shear_modulus"] == json.loads(str(off["plant"]))["shear_modulus"] == 2500.0
    assert z["x"].shape == off["x"].shape == (201, 2 * n)
    rel = np.max(np.abs(z["x"] - off["x"])) / np.max(np.abs(off["x"]))
    assert rel <= 1e-9, rel
    assert np.abs(z["u"]).max() > 0.05            # the loop was closed by the segments
    s = arm.summary()
    assert s["status"] == "completed" and s["rel_dev_offline"] <= 1e-9
    # the run says what it simulated: the rod, and the model the gains were designed on
    assert s["plant"]["kind"] == "cosserat" and s["plant"]["shear_modulus"] == 2500.0 and s["gains_bc"] == "paper"
    assert "plant: Cosserat rod, clamped-free (80 elements, G 2500 Pa, vacuum; from tip-load 0.01 m); gains " \
           "designed on the linear model bc=paper" in out


def test_a_segment_killed_on_the_rod_falls_back_and_the_rod_settles(tmp_path, rod_compiled, domain_id):
    """SIGKILL of the worst segment at 0.5 s (the one whose loss without reconfiguration is unstable
    on the linear model) on the rod plant: its neighbours switch to their fallback rows, the rod
    still settles from a 1 cm tip load, and the summary's replay of the switched loop on the rod
    matches; the same rows with the dead neighbours' terms only dropped do not settle."""
    from sim.params import ModelSpec
    from sim.simulate import settling
    from spawner.faults import worst_dead_segment
    from spawner.replay import offline_replay
    from synthesis.gains import read_gain_dir
    from graph_fixtures import PY, SPAWN, synthesized_gains
    n, T, kill_s = 10, 3.5, 0.5
    gains = synthesized_gains(n)
    victim, rho_no, rho = worst_dead_segment(gains)
    assert rho_no > 1.0 > rho, (victim, rho_no, rho)
    out = tmp_path / "run"
    r = subprocess.run([PY, str(SPAWN), "--n", str(n), "--gains", str(gains), "--duration", str(T),
                        "--domain-id", str(domain_id), "--out", str(out), "--no-plot", "--no-bag",
                        "--plant", "cosserat", "--initial-condition", "tip-load", "--amplitude", "0.01",
                        "--kill", f"{victim}@{kill_s}"], cwd=ROOT, env=node_env(), capture_output=True, text=True,
                       timeout=250)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["reconfigure"] and s["fallback_rows"]
    kill = s["injected_kills"]
    assert len(kill) == 1 and kill[0]["segment"] == victim and abs(kill[0]["sim_time_s"] - kill_s) <= 0.5
    assert s["segments_declared_dead"] == [victim]
    z = np.load(out / "run.npz")
    assert '"kind": "cosserat"' in str(z["plant"])
    rows = z["rows"]
    assert np.all(rows[-1, victim - 1] == 4)                     # the dead one: zero
    assert s["settling_status"] == "settled" and s["tip_settling_s"] <= 3.0, s
    assert s["rel_dev_offline"] <= 1e-9                          # the switched loop, replayed on the rod
    # The fallback rows are what saves it: the same rows with the lost terms dropped do not settle.
    gs = read_gain_dir(gains)
    steps = s["steps"]
    X = offline_replay(ModelSpec(n=n), gs.K, float(z["dt"]), steps, z["x0"], z["events"], rows=rows, fallback=None,
                       plant=z["plant"])
    st = settling(z["t"][: steps + 1], X[:, n - 1])
    assert st["settling_status"] == "not settled", st

