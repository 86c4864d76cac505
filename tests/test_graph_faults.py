"""Faults with real processes: a killed segment, --respawn, malformed messages, Ctrl-C.

The degraded loop after a segment dies: the simulator applies u_i = 0 and the neighbours drop
their terms of segment i, i.e. K_deg = K with row i and column i (of K1 and of K2) zeroed.
"""

import json
import os
import signal
import subprocess
import textwrap
import time

import numpy as np
import pytest

from graph_fixtures import PY, gains_for, node_env, spawned_arm
from sim.beam import state_space
from sim.params import ModelSpec
from sim.simulate import zoh
from synthesis.gains import read_gain_dir

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]

N = 10
DEAD = 5


def _closed_loop(K, dt):
    A, B, _, _ = state_space(ModelSpec(n=N))
    Ad, Bd = zoh(A, B, dt)
    return Ad + Bd @ K


def _degraded(K, i):
    Kd = K.copy()
    Kd[i - 1, :] = 0.0
    for j in (i - 2, i):
        if 0 <= j < N:
            Kd[j, i - 1] = 0.0
            Kd[j, N + i - 1] = 0.0
    return Kd


def _kill_segment(arm, label, after_s):
    time.sleep(after_s)
    pid = arm.spawn_state()["pids"][label]
    os.kill(pid, signal.SIGKILL)


def _stats(out, label):
    return json.loads((out / "stats" / f"{label}.json").read_text())


def test_killed_segment_gets_zero_and_neighbours_drop_its_terms(tmp_path):
    with spawned_arm(n=N, duration=8.0, out_dir=tmp_path / "run",
                     extra_args=("--no-bag", "--no-plot")) as arm:
        _kill_segment(arm, f"segment_{DEAD:02d}", 1.0)
        rc = arm.wait(150)
    out, err = arm.output()
    assert rc == 1, err                        # a node failed
    assert f"segment_{DEAD:02d} died" in err
    z = np.load(arm.out_dir / "run.npz")
    assert z["u"].shape[0] == 800              # the run went on to the end
    s = arm.summary()
    assert s["segments_declared_dead"] == [DEAD]
    # the death is an event of the run, at the step its command stopped coming, and printed as such
    deaths = [e for e in s["events"] if e["kind"] == "death"]
    assert [(e["segment"], e["exit_status"], e["requested"]) for e in deaths] == [(DEAD, -9, False)], s["events"]
    assert deaths[0]["t_s"] == [o for o in s["segment_outages"] if o["segment"] == DEAD][0]["lost_at_s"]
    assert f"event: death of segment {DEAD} (unrequested, exit status -9)" in out, out
    k_dead = int(np.argmax(z["missing"] > 0))
    assert 0 < k_dead < 700 and np.all(z["missing"][k_dead:] == 1)
    assert np.all(z["u"][k_dead:, DEAD - 1] == 0.0)
    for j in (DEAD - 1, DEAD + 1):
        st = _stats(arm.out_dir, f"segment_{j:02d}")
        assert st["neighbour_deaths"] == {str(DEAD): 1}
        assert st["steps_with_dropped_terms"] >= 800 - k_dead - 2
    # After the death the recorded loop is exactly the degraded loop (zero row, dropped terms).
    K = read_gain_dir(gains_for(N), n=N).K
    Acl = _closed_loop(_degraded(K, DEAD), float(z["dt"]))
    x = z["x"]
    tail = range(k_dead + 2, 800)
    err_deg = max(np.max(np.abs(x[k + 1] - Acl @ x[k])) for k in tail)
    assert err_deg <= 1e-12 * np.abs(x).max()
    Afull = _closed_loop(K, float(z["dt"]))
    assert max(np.max(np.abs(x[k + 1] - Afull @ x[k])) for k in tail) > 1e3 * err_deg


#: timeouts of the respawn test (s): the simulator's for a command, a segment's for a neighbour's state
#: (the lockstep defaults, long enough that a live process on a loaded machine is not taken for dead)
RESPAWN_CMD_TIMEOUT, RESPAWN_NB_TIMEOUT = 2.0, 1.0
#: a bound on waiting for an event the timeouts make happen in (timeout sum) s on a quiet machine:
#: that many times the sum, for a loaded one (it only decides failure when the event never comes)
LOAD_ALLOWANCE = 20.0


def _wait_for(what, bound_s, done):
    """Poll ``done()`` every 50 ms until true; fail naming ``what`` after ``bound_s`` s."""
    t_end = time.monotonic() + bound_s
    while not done():
        assert time.monotonic() < t_end, f"{what}: not within {bound_s:g} s"
        time.sleep(0.05)


def _log_has(arm, name, text):
    path = arm.out_dir / "logs" / f"{name}.log"
    return path.exists() and text in path.read_text(errors="replace")


def test_respawn_brings_a_killed_segment_back(tmp_path):
    # The segment is first stopped (SIGSTOP), so it is silent for as long as the test needs: both
    # neighbours must wait for its state and declare it dead, and the simulator must miss its
    # command, however loaded the machine. Then it is killed, the spawner restarts it, and it
    # comes back. Each wait is for its event, bounded from the timeouts (see LOAD_ALLOWANCE).
    with spawned_arm(n=N, duration=12.0, out_dir=tmp_path / "run",
                     extra_args=("--respawn", "--no-bag", "--no-plot",
                                 "--command-timeout", str(RESPAWN_CMD_TIMEOUT),
                                 "--neighbour-timeout", str(RESPAWN_NB_TIMEOUT))) as arm:
        pid = arm.spawn_state()["pids"][f"segment_{DEAD:02d}"]
        os.kill(pid, signal.SIGSTOP)
        try:
            seen = LOAD_ALLOWANCE * (RESPAWN_CMD_TIMEOUT + RESPAWN_NB_TIMEOUT)
            for j in (DEAD - 1, DEAD + 1):
                _wait_for(f"segment_{j:02d} declares {DEAD} dead", seen,
                          lambda: _log_has(arm, f"segment_{j:02d}", f"neighbour(s) [{DEAD}] silent for"))
            _wait_for("the simulator misses its command", seen,
                      lambda: _log_has(arm, "beam_simulator", f"segment(s) [{DEAD}] declared dead"))
        finally:
            os.kill(pid, signal.SIGKILL)
        # a restart is a process start: the fixture's bound for the whole arm's start
        _wait_for(f"segment {DEAD} back", 90.0, lambda: _log_has(arm, "beam_simulator", f"segment {DEAD} is back"))
        rc = arm.wait(170)
    out, err = arm.output()
    assert "respawning" in out, out
    kinds = [(e["kind"], e["segment"]) for e in arm.summary()["events"]]
    assert kinds == [("death", DEAD), ("respawn", DEAD)], kinds
    state = arm.spawn_state()
    assert state["starts"][f"segment_{DEAD:02d}"] == 2
    z = np.load(arm.out_dir / "run.npz")
    assert z["u"].shape[0] == 1200
    assert arm.summary()["segments_declared_dead"] == [DEAD], arm.summary()["segments_declared_dead"]
    assert z["missing"].max() == 1                     # no other segment was ever missed: no false death
    miss = np.nonzero(z["missing"])[0]
    assert miss.size > 0, "the killed segment was never missed"
    k_back = int(miss[-1]) + 1
    assert np.all(z["u"][k_back + 5:, DEAD - 1] != 0.0)
    # Both neighbours waited for the stopped segment's state, declared it dead once, and took it
    # back once it spoke again.
    deaths, revivals = [], []
    for j in (DEAD - 1, DEAD + 1):
        st = _stats(arm.out_dir, f"segment_{j:02d}")
        deaths.append(st["neighbour_deaths"].get(str(DEAD), 0))
        revivals.append(st["neighbour_revivals"].get(str(DEAD), 0))
    assert deaths == revivals == [1, 1], (deaths, revivals)
    # The full loop again at the end. A neighbour takes the restarted segment back once its state
    # has come on time for recover_steps steps; as a lockstep segment does not wait for a neighbour
    # it holds dead, that is a race the restarted process wins some steps after its return (how
    # many depends on the load): the loop is exact from then on, for at least the last second.
    assert all(_stats(arm.out_dir, f"segment_{j:02d}")["mode"] == "nominal" for j in (DEAD - 1, DEAD + 1))
    K = read_gain_dir(gains_for(N), n=N).K
    Acl = _closed_loop(K, float(z["dt"]))
    x = z["x"]
    err = np.array([np.max(np.abs(x[k + 1] - Acl @ x[k])) for k in range(1200)])
    exact = err <= 1e-12 * np.abs(x).max()
    assert not exact[max(0, k_back - 10):k_back].all()         # degraded while it was dead
    k_full = int(np.nonzero(~exact)[0][-1]) + 1                 # the full loop from here to the end
    assert k_back <= k_full <= 1200 - 100, (k_back, k_full)
    assert rc == 1


INJECT = textwrap.dedent("""
    import math, sys, time
    import rclpy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    rclpy.init()
    node = rclpy.create_node("injector", namespace="/test")
    q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    now = {"k": None}
    node.create_subscription(Clock, "/clock",
                             lambda m: now.update(k=(m.clock.sec * 10**9 + m.clock.nanosec) // 10**7), 1)
    st = node.create_publisher(JointState, "/arm/segment_03/state", q)
    cmd = node.create_publisher(JointState, "/arm/segment_03/command", q)
    t_end = time.monotonic() + 60
    while (now["k"] is None or now["k"] < 100) and time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    # matched before the first round: 02 and 04 read the state, the simulator the command
    while (st.get_subscription_count() < 2 or cmd.get_subscription_count() < 1) and time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    def msg(name, pos, vel, eff, stamp_ns):
        m = JointState(); m.name = name; m.position = pos; m.velocity = vel; m.effort = eff
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        return m
    for rep in range(5):
        k = now["k"]
        dt = 10**7
        for m in (msg(["segment_03"], [math.nan], [0.0], [], (k + 1) * dt),
                  msg(["segment_03"], [0.0], [math.inf], [], (k + 1) * dt),
                  msg(["segment_03"], [0.0, 1.0], [0.0], [], (k + 1) * dt),
                  msg(["segment_09"], [0.0], [0.0], [], (k + 1) * dt),
                  msg(["segment_03"], [0.0], [0.0], [], (k + 1) * dt + 1234),
                  msg(["segment_03"], [0.0], [0.0], [], (k - 50) * dt),
                  msg(["segment_03"], [0.0], [0.0], [], (k + 60) * dt)):
            st.publish(m)
        for m in (msg(["segment_03"], [], [], [math.nan], k * dt),
                  msg(["segment_07"], [], [], [0.0], k * dt),
                  msg(["segment_03"], [], [], [1.0, 2.0], k * dt),
                  msg(["segment_03"], [], [], [0.0], (k - 50) * dt)):
            cmd.publish(m)
        t = time.monotonic()
        while time.monotonic() - t < 0.2:
            rclpy.spin_once(node, timeout_sec=0.05)
    print("injected", now["k"])
""")


def test_malformed_messages_are_dropped_counted_and_do_not_disturb_the_loop(tmp_path):
    # The injecting node is a stranger on segment 3's topics: --on-rogue log lets its messages through
    # to the validation this test is about (with the default, fault, they would be ignored unread).
    with spawned_arm(n=N, duration=0, out_dir=tmp_path / "run",
                     extra_args=("--no-plot", "--on-rogue", "log")) as arm:
        r = subprocess.run([PY, "-c", INJECT], env=node_env(arm.env), capture_output=True, text=True, timeout=90)
        assert r.returncode == 0 and "injected" in r.stdout, r.stderr
        time.sleep(0.5)
        rc = arm.stop()
    out, err = arm.output()
    assert rc == 0, err
    s = arm.summary()
    assert s["rel_dev_offline"] <= 1e-9           # nothing malformed reached the loop
    for j in (2, 4):
        st = _stats(arm.out_dir, f"segment_{j:02d}")
        mal, drop = st["malformed"], st["dropped"]
        assert mal.get("nonfinite", 0) >= 10 and mal.get("length", 0) >= 5, st
        assert mal.get("name", 0) >= 5 and mal.get("stamp", 0) >= 5, st
        assert drop.get("stale", 0) >= 5 and drop.get("future", 0) >= 5, st
    sim = json.loads((arm.out_dir / "simulator.json").read_text())
    assert sim["malformed"].get("nonfinite", 0) >= 5 and sim["malformed"].get("name", 0) >= 5
    assert sim["malformed"].get("length", 0) >= 5 and sim["dropped"].get("stale", 0) >= 5
    log = (arm.out_dir / "logs" / "segment_02.log").read_text()
    assert 0 < log.count("dropped malformed message") <= 5   # logged, throttled


SERVICES = textwrap.dedent("""
    import sys, time
    import rclpy
    from std_srvs.srv import Trigger
    rclpy.init()
    node = rclpy.create_node("caller", namespace="/test")
    for name in sys.argv[1:]:
        cli = node.create_client(Trigger, f"/arm/beam_simulator/{name}")
        assert cli.wait_for_service(timeout_sec=20), name
        fut = cli.call_async(Trigger.Request())
        rclpy.spin_until_future_complete(node, fut, timeout_sec=20)
        print(name, fut.result().success, fut.result().message)
        time.sleep(0.5)
""")


def test_ctrl_c_leaves_a_complete_bag_and_services_act_exactly(tmp_path):
    with spawned_arm(n=N, duration=0, out_dir=tmp_path / "run", extra_args=("--no-plot",)) as arm:
        r = subprocess.run([PY, "-c", SERVICES, "kick", "reset"], env=node_env(arm.env), capture_output=True,
                           text=True, timeout=90)
        assert r.returncode == 0, r.stderr
        assert "kick True" in r.stdout and "reset True" in r.stdout
        time.sleep(0.5)
        arm.proc.send_signal(signal.SIGINT)       # Ctrl-C
        rc = arm.wait(60)
    out, err = arm.output()
    assert rc == 0, err
    s = arm.summary()
    assert [e["kind"] for e in s["events"]] == ["kick", "reset"]
    kick, reset = s["events"]
    assert kick["segment"] == N and reset["segment"] is None and kick["t_s"] < reset["t_s"]
    # the reset ends the kick's window
    assert kick["recovery_status"] in ("recovered", "not recovered")
    assert kick["horizon_s"] <= reset["t_s"] - kick["t_s"] + 1e-9
    assert s["rel_dev_offline"] <= 1e-9            # the offline replay with the same events
    steps = s["steps"]
    assert steps > 50
    from rosbags.rosbag2 import Reader
    counts = {}
    with Reader(arm.out_dir / "bag") as rd:
        total = rd.message_count
        for c, _, _ in rd.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
    assert sum(counts.values()) == total
    # The default bag: the whole arm at every step 0..steps, the last one included.
    assert counts["/arm/joint_states"] in (steps, steps + 1), (counts, steps)
    assert not any("/segment_" in t for t in counts), sorted(counts)
    # No orphans: every process of the graph is gone.
    for pid in arm.spawn_state()["pids"].values():
        assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"


def test_sigusr1_dumps_the_stacks_and_a_stop_is_clean(tmp_path):
    """SIGUSR1 (sent by the spawner before a SIGKILL) writes every thread's stack into the node's
    log without disturbing it; the stop after it needs no SIGKILL and every process exits 0."""
    with spawned_arm(n=4, duration=0, out_dir=tmp_path / "run",
                     extra_args=("--no-bag", "--no-plot")) as arm:
        pid = arm.spawn_state()["pids"]["segment_02"]
        log = arm.out_dir / "logs" / "segment_02.log"
        os.kill(pid, signal.SIGUSR1)
        t0 = time.monotonic()
        # faulthandler writes one thread after the other: wait for the main thread's stack too
        while not ("most recent call first" in log.read_text() and "segment_node.py" in log.read_text()) \
                and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        text = log.read_text()
        assert "most recent call first" in text and "segment_node.py" in text, text[-2000:]
        time.sleep(0.5)
        os.kill(pid, 0)                                   # still alive, still stepping
        rc = arm.stop(60)
    out, err = arm.output()
    assert rc == 0, err
    assert "SIGKILL" not in out + err and "at stop" not in err
    assert "missing commands 0" in out, out
