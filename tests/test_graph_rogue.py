"""A stranger's publisher on the arm's topics is detected and acted on (docs/GRAPH.md "Who may publish").

One lockstep run at N = 6 (module scope): segment 6 is killed at 1 s of sim time (``--kill``) and
started again by the test with the spawner's command line (the spawner restarts no segment it
killed on purpose); its new publishers must raise no alarm; then a stranger process (a plain rclpy node)
publishes JointState on ``/arm/segment_03/command`` for a few seconds, and afterwards another on
``/arm/segment_04/state``. The test reads each stranger's GID from the graph API itself, in the
stranger's process. With ``--on-rogue fault`` segment 3's command is zeroed while its stranger
is there and segments 3 and 5 switch to their fallback rows while segment 4's stranger is there;
a second, shorter run with ``--on-rogue log`` only logs, and a third in real time zeroes the command.
"""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from arm.rogue import POLL_S
from graph_fixtures import PY, ROOT, node_env, spawned_arm

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

N = 6
STRANGER = r'''
import sys, time
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from soft_arm.qos import STEP_QOS
topic, label, secs = sys.argv[1], sys.argv[2], float(sys.argv[3])
rclpy.init()
node = Node("stranger")
pub = node.create_publisher(JointState, topic, STEP_QOS)
gid = ""
for _ in range(200):
    for info in node.get_publishers_info_by_topic(topic):
        if info.node_name == "stranger":
            gid = bytes(info.endpoint_gid).hex()
    if gid:
        break
    time.sleep(0.01)
print(gid, flush=True)
m = JointState()
m.name = [label]
if topic.endswith("/command"):
    m.effort = [50.0]
else:
    m.position, m.velocity = [0.5], [0.0]
t_end = time.monotonic() + secs
while time.monotonic() < t_end:
    pub.publish(m)            # stamp 0: stale for the arm, so only the graph can tell it is there
    time.sleep(0.05)
node.destroy_publisher(pub)
node.destroy_node()
rclpy.shutdown()
'''


def _stranger(env, topic, label, secs):
    """Run a stranger for ``secs`` wall s; returns its GID (hex) as the graph API named it.

    The arm's nodes see it about a second after it is created (discovery), and count it after 2 s
    more: ``secs`` = 6 leaves it about 3 s as a rogue.
    """
    p = subprocess.Popen([PY, "-c", STRANGER, topic, label, str(secs)], cwd=ROOT, env=node_env(env),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = p.communicate(timeout=secs + 60)
    assert p.returncode == 0, err[-2000:]
    gid = out.strip().splitlines()[0] if out.strip() else ""
    assert gid, err[-2000:]
    return gid


def _all_seen_leaving(logs: Path, gids: dict) -> bool:
    """Every node that logged a stranger (simulator or segment) has logged its leaving too, and
    every stranger was logged by some node."""
    texts = [f.read_text(errors="replace") for f in logs.glob("*.log")]
    for g in gids.values():
        seen = [t for t in texts if f": gid {g}, node" in t]
        if not seen or not all(f"(gid {g}) has left" in t for t in seen):
            return False
    return True


def _wait_for(pred, timeout, what):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, what
        time.sleep(0.1)


def _process_of(arm, name, timeout=60.0):
    """(argv, environment) of the spawner's process ``name``, read from /proc while it runs."""
    t0 = time.monotonic()
    while True:
        pid = arm.spawn_state().get("pids", {}).get(name)
        if pid:
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[:-1]
                env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
                return pid, [a.decode() for a in argv], dict(e.decode().split("=", 1) for e in env if b"=" in e)
            except OSError:
                pass
        assert time.monotonic() - t0 < timeout, f"no process {name}"
        time.sleep(0.05)


def _gone(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z"


def _run(domain, on_rogue, strangers, respawn=False, mode="lockstep"):
    extra = ["--on-rogue", on_rogue, "--no-plot", "--no-bag"]
    if respawn:
        extra += ["--kill", "6@1.0"]
    again = None
    with spawned_arm(n=N, domain_id=domain, mode=mode, duration=0, extra_args=extra, wait_running=False) as arm:
        try:
            if respawn:
                # The spawner does not restart a segment it killed on purpose: the test starts
                # segment 6 again with the spawner's own command line and environment.
                pid, argv, env = _process_of(arm, "segment_06")
            _wait_for(arm.running, 90, "the arm is not running")
            tools_env = dict(arm.spawn_state()["env"])     # the domain and DDS profile a client needs
            log = arm.out_dir / "logs" / "beam_simulator.log"
            if respawn:
                _wait_for(lambda: _gone(pid), 30, "segment 6 was not killed")
                again = subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                                         stderr=open(arm.out_dir / "logs" / "segment_06_again.log", "w"))
                # Its new handshake has reached the simulator (the roster changed); then longer than
                # the persistence with the old writer (lease not expired) and the new one on the graph.
                _wait_for(lambda: "segment 6 announced new publishers" in log.read_text(), 60, "no new handshake")
                time.sleep(3.0)
            gids = {topic: _stranger(tools_env, topic, label, secs) for topic, label, secs in strangers}
            # The strangers have exited; each watcher logs "has left" at its next look at the graph
            # (every arm.rogue.POLL_S) once discovery drops the stranger's writer: wait for those
            # lines, not for a fixed time.
            _wait_for(lambda: _all_seen_leaving(arm.out_dir / "logs", gids), 30 + 10 * POLL_S,
                      f"not every stranger was seen leaving: {gids}")
            assert arm.stop() == 0, arm.output()[1][-3000:]
        finally:
            if again is not None and again.poll() is None:
                again.send_signal(signal.SIGINT)
                try:
                    again.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    again.kill()
                    again.wait()
        out = arm.out_dir
        return {"summary": arm.summary(), "gids": gids, "z": dict(np.load(out / "run.npz")),
                "sim": json.loads((out / "simulator.json").read_text()), "stdout": arm.output()[0],
                "stats": {f.stem: json.loads(f.read_text()) for f in (out / "stats").glob("*.json")},
                "log": log.read_text()}


CMD3, STATE4 = "/arm/segment_03/command", "/arm/segment_04/state"


@pytest.fixture(scope="module")
def fault_run():
    return _run(None, "fault", [(CMD3, "segment_03", 6.0), (STATE4, "segment_04", 6.0)], respawn=True)


def test_both_strangers_are_named_in_the_summary_and_nothing_else(fault_run):
    s, gids = fault_run["summary"], fault_run["gids"]
    found = {r["topic"]: r for r in s["rogue_publishers"]}
    assert s["rogue_count"] == 2 and set(found) == {CMD3, STATE4}, s["rogue_publishers"]
    for topic, gid in gids.items():
        assert found[topic]["gid"] == gid and found[topic]["node"] == "/stranger", found[topic]
        assert found[topic]["first_seen_s"] is not None and found[topic]["first_seen_s"] > 1.0
    assert found[CMD3]["action"] == "ignored_command" and found[STATE4]["action"] == "neighbour_lost"
    # the printed summary names them
    for topic, gid in gids.items():
        assert f"rogue publisher on {topic}: gid {gid}" in fault_run["stdout"]
    # logged once each (found, then gone)
    log = fault_run["log"]
    assert log.count(f"rogue publisher on {CMD3}: gid") == 1 and f"{CMD3} (gid {gids[CMD3]}) has left" in log


def test_the_respawned_segment_raised_no_alarm(fault_run):
    s = fault_run["summary"]
    assert [k["segment"] for k in s["injected_kills"]] == [6]
    assert not any("segment_06" in r["topic"] or "segment_05" in r["topic"] for r in s["rogue_publishers"])
    assert "segment 6 announced new publishers" in fault_run["log"]


def test_the_command_of_the_segment_with_a_stranger_on_its_topic_was_zeroed(fault_run):
    z, sim = fault_run["z"], fault_run["sim"]
    (r,) = sim["rogues"]
    assert r["topic"] == CMD3 and r["left_s"] is not None and r["left_s"] > r["first_seen_s"]
    dt = float(z["dt"])
    rows, u = z["rows"], z["u"]
    seen, left = int(round(r["first_seen_s"] / dt)), int(round(r["left_s"] / dt))
    zero = rows[:, 2] == 4
    # Before the stranger came segment 3 commanded; while it was there (from detection, 2 s of
    # wall time after it was first seen, to its leaving) its command was zero; afterwards it is back.
    assert not zero[:seen].any()
    outage = [o for o in fault_run["summary"]["segment_outages"] if o["segment"] == 3]
    assert len(outage) == 1 and outage[0]["lost_at_s"] >= r["first_seen_s"] and outage[0]["back_at_s"] is not None
    a, b = int(round(outage[0]["lost_at_s"] / dt)), int(round(outage[0]["back_at_s"] / dt))
    assert b - 2 <= left <= b + 2 and b - a >= 10
    assert np.all(u[a:b, 2] == 0.0) and np.all(z["missing"][a:b] >= 1)
    assert not zero[b + 5:].any()
    assert sim["rogue_dropped"] >= 1


def test_the_neighbours_of_the_segment_with_a_stranger_on_its_state_fell_back(fault_run):
    z, stats = fault_run["z"], fault_run["stats"]
    rows = z["rows"]
    dt = float(z["dt"])
    recs = {k: st["rogues"] for k, st in stats.items() if st.get("rogues")}
    assert set(recs) == {"segment_03", "segment_05"}, recs     # the two that read segment 4's state
    for st in recs.values():
        assert [(r["topic"], r["action"]) for r in st] == [(STATE4, "neighbour_lost")]
    r3, r5 = recs["segment_03"][0], recs["segment_05"][0]
    for col, code, r in ((2, 2, r3), (4, 1, r5)):          # 3: right_lost, 5: left_lost
        k0, k1 = int(round(r["first_seen_s"] / dt)), int(round(r["left_s"] / dt))
        fell_back = np.flatnonzero(rows[:, col] == code)
        assert len(fell_back) >= 10 and fell_back[0] >= k0 and fell_back[-1] <= k1 + 10, (col, k0, k1)
    s = fault_run["summary"]
    assert 3 not in s["segments_off_nominal_at_end"] and 5 not in s["segments_off_nominal_at_end"]


def test_with_log_the_stranger_is_only_logged():
    run = _run(None, "log", [(CMD3, "segment_03", 6.0)])
    s = run["summary"]
    assert s["rogue_count"] == 1
    (r,) = s["rogue_publishers"]
    assert r["topic"] == CMD3 and r["gid"] == run["gids"][CMD3] and r["action"] == "logged"
    assert not (run["z"]["rows"][:, 2] == 4).any() and not any(o["segment"] == 3 for o in s["segment_outages"])
    assert run["sim"]["rogue_dropped"] == 0


def test_in_real_time_too_the_command_is_zeroed_while_the_stranger_is_there():
    # A simulator that falls behind real time (no slack before its ticks) must still look at the graph.
    run = _run(None, "fault", [(CMD3, "segment_03", 6.0)], mode="realtime")
    s = run["summary"]
    (r,) = s["rogue_publishers"]
    assert r["topic"] == CMD3 and r["gid"] == run["gids"][CMD3] and r["action"] == "ignored_command"
    (rec,) = run["sim"]["rogues"]
    outage = [o for o in s["segment_outages"] if o["segment"] == 3 and o["lost_at_s"] >= rec["first_seen_s"]]
    assert len(outage) == 1 and outage[0]["back_at_s"] is not None, s["segment_outages"]
    # back once the stranger has left: at once, or a few steps later when its first commands were late
    assert -0.02 <= outage[0]["back_at_s"] - rec["left_s"] <= 0.5, (outage, rec)
