"""A segment dies mid-run and the arm survives: its neighbours switch to their fallback rows.

At N = 10 with the default (fault-tolerant) gains, the segment whose loop without
reconfiguration is the most unstable is killed (SIGKILL of its process) at 1 s of sim time and
the tip is kicked at 2 s. With reconfiguration the tip is back within 5 % of the kick's peak
within 10 s, and the lockstep run equals the offline switched loop; with ``--no-reconfigure``
the same run diverges and the simulator's divergence bound ends it. In real time at 100 Hz the
same kill and kick end the same way: the victim is declared dead (and nobody else), its
neighbours switch to their fallback rows, the tip recovers, and the beam is exactly the plant
driven by the commands the simulator applied (the offline switched loop is not the reference
there: real-time commands use states up to a sample late).
"""

import json
import subprocess

import pytest
import yaml

from graph_fixtures import PY, ROOT, SPAWN, node_env, plant_replay_dev, synthesized_gains

pytestmark = [pytest.mark.ros, pytest.mark.timeout(400)]

KILL_S, KICK_S = 1.0, 2.0


@pytest.fixture(scope="module")
def gains():
    return synthesized_gains(10)


@pytest.fixture(scope="module")
def victim(gains):
    from spawner.faults import worst_dead_segment
    seg, rho_no, rho = worst_dead_segment(gains)
    assert rho_no > 1.0 > rho, (seg, rho_no, rho)      # the case the fallback rows exist for
    return seg


def _run(tmp, gains, victim, domain, *extra, duration=13.0):
    out = tmp / "run"
    r = subprocess.run([PY, str(SPAWN), "--n", "10", "--gains", str(gains), "--duration", str(duration),
                        "--domain-id", str(domain), "--out", str(out), "--no-plot",
                        "--kill", f"{victim}@{KILL_S}", "--kick-at", str(KICK_S), *extra],
                       cwd=ROOT, env=node_env(), capture_output=True, text=True, timeout=300)
    return r, out, json.loads((out / "summary.json").read_text())


def test_with_reconfiguration_the_arm_recovers_from_a_dead_segment(tmp_path, gains, victim, domain_id):
    from spawner.faults import recovery_after_kick
    r, out, s = _run(tmp_path, gains, victim, domain_id)
    assert r.returncode == 0, r.stderr[-3000:]
    assert s["status"] == "completed" and s["reconfigure"] and s["fallback_rows"]
    kill = s["injected_kills"]
    assert len(kill) == 1 and kill[0]["segment"] == victim and abs(kill[0]["sim_time_s"] - KILL_S) <= 0.5
    assert s["segments_declared_dead"] == [victim]
    assert s["rel_dev_offline"] <= 1e-9                  # the switched loop, replayed offline
    rec = recovery_after_kick(out / "run.npz", KICK_S)
    assert rec["recovered_after_s"] is not None and rec["recovered_after_s"] <= 10.0, rec
    # the summary names both events, the kick with the same recovery
    ev = {e["kind"]: e for e in s["events"]}
    assert set(ev) == {"kill", "kick"}, s["events"]
    assert ev["kill"]["segment"] == victim and ev["kill"]["requested"] and ev["kill"]["t_s"] == kill[0]["sim_time_s"]
    assert ev["kick"]["recovery_status"] == "recovered"
    # the same instant of recovery (the kick lands a step or more after the call at KICK_S)
    assert abs(ev["kick"]["t_s"] + ev["kick"]["recovery_s"] - (KICK_S + rec["recovered_after_s"])) <= 1e-6
    assert f"event: kill of segment {victim} at" in r.stdout and "event: kick of 0.1 m/s on segment 10" in r.stdout
    # The neighbours switched (and were told by the stats); the rows are in run.npz and in the bag.
    import numpy as np
    rows = np.load(out / "run.npz")["rows"]
    k = int(round(kill[0]["sim_time_s"] / 0.01)) + 150
    if victim > 1:
        assert rows[k, victim - 2] == 2                  # the left neighbour: right_lost
    if victim < 10:
        assert rows[k, victim] == 1                      # the right neighbour: left_lost
    assert rows[k, victim - 1] == 4                      # the dead one: zero
    assert s["mode_switches"] >= (victim > 1) + (victim < 10)
    from rosbags.highlevel import AnyReader
    with AnyReader([out / "bag"]) as reader:
        conns = [c for c in reader.connections if c.topic == "/diagnostics"]
        assert conns, "no /diagnostics in the bag"
        modes = {}
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            for st in msg.status:
                modes.setdefault(st.hardware_id, set()).add({kv.key: kv.value for kv in st.values}["mode"])
    nb = f"segment_{victim - 1:02d}" if victim > 1 else f"segment_{victim + 1:02d}"
    assert modes[nb] >= {"nominal"} and len(modes[nb]) >= 2, modes
    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())
    assert any(t["topic_metadata"]["name"] == "/diagnostics"
               for t in meta["rosbag2_bagfile_information"]["topics_with_message_count"])


def test_without_reconfiguration_the_same_failure_diverges(tmp_path, gains, victim, domain_id):
    r, out, s = _run(tmp_path, gains, victim, domain_id, "--no-reconfigure", "--no-bag", duration=30.0)
    assert r.returncode == 1, r.stderr[-3000:]
    assert s["status"].startswith("diverged at step ") and not s["reconfigure"]
    assert s["settling_status"] == "unstable" and s["steps"] < 3000
    kick = [e for e in s["events"] if e["kind"] == "kick"]
    assert kick and kick[0]["recovery_status"] == "unstable" and kick[0]["recovery_s"] is None
    assert s["rel_dev_offline"] <= 1e-9                  # the dropped-terms loop, replayed offline


def test_in_real_time_the_arm_recovers_from_a_dead_segment(tmp_path, gains, victim):
    import numpy as np
    from spawner.faults import recovery_after_kick
    r, out, s = _run(tmp_path, gains, victim, 27, "--mode", "realtime", "--no-bag")
    assert r.returncode == 0, r.stderr[-3000:]
    assert s["status"] == "completed" and s["mode"] == "realtime" and s["steps"] == 1300
    kill = s["injected_kills"]
    assert len(kill) == 1 and kill[0]["segment"] == victim
    assert s["segments_declared_dead"] == [victim]
    z = np.load(out / "run.npz")
    assert plant_replay_dev(z, 10, 0.01) <= 1e-9
    rec = recovery_after_kick(out / "run.npz", KICK_S)
    assert rec["recovered_after_s"] is not None and rec["recovered_after_s"] <= 10.0, rec
    rows = z["rows"]
    k = int(round(kill[0]["sim_time_s"] / 0.01)) + 150
    # In real time a command may come after its tick (a loaded machine): the simulator then
    # holds the previous one (row "reused", 5). Every command taken in the 50 steps from k on
    # was computed with the fallback row (how many came on time is the machine's load: 56 % of a
    # neighbour's were late once at load 23).
    for j, row in ((victim - 1, 2), (victim + 1, 1)):      # left: right_lost; right: left_lost
        if 1 <= j <= 10:
            window = rows[k:k + 50, j - 1]
            taken = window[window != 5]
            assert len(taken) >= 1 and (taken == row).all(), (j, window.tolist())
    assert (rows[k:k + 50, victim - 1] == 4).all()
