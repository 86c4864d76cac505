"""The arm across three test hosts (network namespaces): simulator; segments 1-5; segments 6-10.

Every host runs ``scripts/spawn.py --plan PLAN --host NAME`` inside its own namespace
(``scripts/netns_hosts.py``); shared memory is off, so every message between hosts crosses a
veth link, and the links' byte counters show it. Skipped with a one-line reason where
namespaces cannot be made (not root, no ``ip netns``).
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from graph_fixtures import gains_for, node_env, synthesized_gains
from spawner.netns import available

ROOT = Path(__file__).resolve().parents[1]
_WHY = available()
pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(400),
              pytest.mark.skipif(bool(_WHY), reason=f"test hosts need network namespaces: {_WHY}")]

# The graph probe looks for other machines' arms on the domain: not the subject here.
SPAWN_ARGS = ["--skip-check", "--no-plot", "--probe-timeout", "0"]
NO_PROBE = ["--probe-timeout", "0"]
#: The lockstep run across hosts: 2000 steps at 100 Hz, long enough for the three hosts' node
#: listings to finish while the graph is up.
DURATION_S, STEPS = 20.0, 2000


# The 10.213.X.0/24 subnet is this module's own (fixed namespace names, one netns module at a time);
# X is not the DDS domain, which is leased (the domain_id fixture) and written into the plan.
def _plan(tmp_path, domain, gains, **extra):
    d = {"n": 10, "hosts": {"sim": {"address": "10.213.71.1", "simulator": True, "recorder": True},
                            "a": {"address": "10.213.71.2", "segments": "1-5"},
                            "b": {"address": "10.213.71.3", "segments": "6-10"}},
         "domain_id": domain, "gains": str(gains), **extra}
    f = tmp_path / "plan.yaml"
    f.write_text(yaml.safe_dump(d, sort_keys=False))
    return f


def _wait_started(out: Path, timeout=120.0) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if (out / "sim" / "started.json").exists():
            return True
        time.sleep(0.2)
    return False


def _node_list(hosts, name, out: Path, want=None, attempts: int = 3) -> list:
    """``ros2 node list`` on host ``name``; repeated (at most ``attempts`` times) while it lacks a node of
    ``want``: discovery across hosts on a loaded machine can take longer than one listing waits."""
    for _ in range(attempts):
        names = _node_list_once(hosts, name, out)
        if want is None or names == want:
            break
    return names


def _node_list_once(hosts, name, out: Path) -> list:
    env = node_env(json.loads((out / name / "spawn.json").read_text())["env"])
    r = subprocess.run(hosts.exec_argv(name, [sys.executable, "-m", "ros2lite", "node", "list"]), env=env,
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    # The listing started this host's ros2 daemon; stop it, so that nothing of the test outlives the run.
    subprocess.run(hosts.exec_argv(name, [sys.executable, "-m", "ros2lite", "daemon", "stop"]), env=env,
                   capture_output=True, text=True, timeout=60, cwd=ROOT)
    return sorted(line.strip() for line in r.stdout.splitlines() if line.strip().startswith("/arm/"))


def _ns_gone(prefix: str) -> bool:
    return not any(line.startswith(prefix + "-") for line in
                   subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.splitlines())


def test_three_hosts_lockstep_equals_offline_and_every_host_sees_the_graph(tmp_path, domain_id):
    from spawner.netns import run_plan
    from sim.params import ModelSpec
    from sim.simulate import simulate
    from synthesis.gains import read_gain_dir
    gains = synthesized_gains(10)
    plan = _plan(tmp_path, domain_id, gains, duration=DURATION_S)
    out = tmp_path / "run"
    seen = {}

    want = sorted([f"/arm/segment_{i:02d}" for i in range(1, 11)] + ["/arm/beam_simulator", "/arm/recorder"])

    def during(hosts, procs):
        assert _wait_started(out), "the simulator host never started stepping"
        # The three listings at once: one after another they outlasted the run on a loaded machine.
        with ThreadPoolExecutor(3) as pool:
            for name, names in zip(("sim", "a", "b"), pool.map(lambda h: _node_list(hosts, h, out, want),
                                                              ("sim", "a", "b"))):
                seen[name] = names
    r = run_plan(plan, out, order=["a", "b", "sim"], spawn_args=NO_PROBE, on_running=during)
    assert r["status"] == {"sim": 0, "a": 0, "b": 0}, r
    assert r["left_running"] == {"sim": 0, "a": 0, "b": 0}, r
    want = sorted([f"/arm/segment_{i:02d}" for i in range(1, 11)] + ["/arm/beam_simulator", "/arm/recorder"])
    for name in ("sim", "a", "b"):
        assert [x for x in seen[name] if x in want] == want, (name, seen[name])
    # The data crossed the links: every host sent and received (shared memory is off) ...
    for name in ("sim", "a", "b"):
        assert r["bytes"][name]["from_host"] > 200_000 and r["bytes"][name]["to_host"] > 200_000, r["bytes"]
        assert r["default_route"][name] is False
    assert _ns_gone(r["prefix"])
    # ... and the run is the offline loop.
    z = np.load(out / "sim" / "run.npz")
    K = read_gain_dir(gains, n=10).K
    ref = simulate(ModelSpec(n=10), K, dt=float(z["dt"]), T=z["u"].shape[0] * float(z["dt"]))
    assert z["u"].shape[0] == STEPS
    assert float(np.max(np.abs(z["x"] - ref.x))) <= 1e-9 * float(np.max(np.abs(ref.x)))
    s = json.loads((out / "sim" / "summary.json").read_text())
    assert s["status"] == "completed" and s["missing_commands"] == 0 and s["late_periods"] == 0
    for name in ("sim", "a", "b"):
        hs = json.loads((out / name / "host_summary.json").read_text())
        assert hs["status"] == 0 and hs["host"] == name
    assert json.loads((out / "a" / "host_summary.json").read_text())["run_end"] == [f"run finished at step {STEPS}"]
    assert (out / "sim" / "bag" / "metadata.yaml").exists()
    rec = json.loads((out / "sim" / "recorder.json").read_text())
    assert rec["total_gaps"] == 0 and rec["received"]["/arm/joint_states"] == STEPS + 1, rec["gaps"]
    assert rec["received"]["/diagnostics"] > 0           # the statuses of the segments on hosts a and b
    assert s["recorder_gaps"] == 0
    assert (out / "a" / "logs" / "segment_01.log").exists() and not (out / "a" / "logs" / "beam_simulator.log").exists()
    # The simulator host's summary has the results of all 10 segments: those of hosts a and b from
    # their final /diagnostics statuses, equal to the stats files those hosts wrote.
    from arm.segment import result_of_stats
    res = s["segment_results"]
    assert sorted(res, key=int) == [str(i) for i in range(1, 11)] and s["segments_without_results"] == [], res
    for i in range(1, 11):
        host = "a" if i <= 5 else "b"
        r = res[str(i)]
        assert r["source"] == "diagnostics" and r["final"] is True and r["host"] == host, (i, r)
        own = result_of_stats(json.loads((out / host / "stats" / f"segment_{i:02d}.json").read_text()))
        assert {k: r[k] for k in own} == own, (i, r, own)
        assert r["commands"] == STEPS and r["mode"] == "nominal" and r["lost_neighbours"] == [], (i, r)
    assert not (out / "sim" / "stats" / "segment_01.json").exists()


def test_three_hosts_discovery_server_mode(tmp_path, domain_id):
    from spawner.netns import run_plan
    gains = gains_for(10)
    # Long enough for the node lists to finish while the graph is still up.
    plan = _plan(tmp_path, domain_id, gains, duration=20.0, discovery={"mode": "server", "server_host": "sim"})
    out = tmp_path / "run"
    seen = {}
    want = sorted([f"/arm/segment_{i:02d}" for i in range(1, 11)] + ["/arm/beam_simulator", "/arm/recorder"])

    def during(hosts, procs):
        assert _wait_started(out)
        with ThreadPoolExecutor(2) as pool:
            seen["a"], seen["b"] = pool.map(lambda h: _node_list(hosts, h, out, want), ("a", "b"))
    r = run_plan(plan, out, order=["sim", "a", "b"], spawn_args=SPAWN_ARGS, on_running=during)
    assert r["status"] == {"sim": 0, "a": 0, "b": 0}, r
    assert "fast-discovery-server" in " ".join(json.loads((out / "sim" / "spawn.json").read_text())["pids"]) or \
        (out / "sim" / "logs" / "discovery_server.log").exists()
    assert seen["a"] == want and seen["b"] == want, seen
    assert json.loads((out / "sim" / "recorder.json").read_text())["total_gaps"] == 0
    env = json.loads((out / "a" / "spawn.json").read_text())["env"]
    assert env["ROS_DISCOVERY_SERVER"] == "10.213.71.1:11811" and env["ROS_SUPER_CLIENT"] == "TRUE"
    s = json.loads((out / "sim" / "summary.json").read_text())
    assert s["status"] == "completed" and s["max_abs_dev_offline"] <= 1e-9
    assert _ns_gone(r["prefix"])


def test_simulator_host_lost(tmp_path, domain_id):
    from spawner.netns import run_plan
    gains = gains_for(10)
    plan = _plan(tmp_path, domain_id, gains, duration=8.0, host_lost_timeout=3.0)
    out = tmp_path / "run"
    when = {}

    def during(hosts, procs):
        assert _wait_started(out)
        time.sleep(1.0)
        hosts.set_link("sim", False)          # the simulator host drops off the network
        when["down"] = time.monotonic()
    r = run_plan(plan, out, order=["sim", "a", "b"], spawn_args=SPAWN_ARGS, on_running=during)
    assert r["status"]["a"] == 1 and r["status"]["b"] == 1, r
    assert r["left_running"] == {"sim": 0, "a": 0, "b": 0}, r
    for name in ("a", "b"):
        console = (out / f"{name}.console.log").read_text()
        assert console.count("simulator host lost") == 1, console
        hs = json.loads((out / name / "host_summary.json").read_text())
        assert hs["status"] == 1 and all(v == 5 for v in hs["exit_statuses"].values()), hs
        for i in (range(1, 6) if name == "a" else range(6, 11)):
            log = (out / name / "logs" / f"segment_{i:02d}.log").read_text()
            assert log.count("simulator host lost") == 1, log
    # The simulator host ran to its end alone (zeros for the silent segments).
    s = json.loads((out / "sim" / "summary.json").read_text())
    assert s["segments_declared_dead"] == list(range(1, 11)), s
    assert _ns_gone(r["prefix"])
