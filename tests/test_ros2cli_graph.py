"""The ``ros2`` CLI against a spawned arm (scripts/spawn.py via tests/graph_fixtures.py).

Every command runs as its own process (``python -m ros2lite``, the console script's code) with
only the environment the spawner hands to clients, as a user's second shell would. The
read-only queries run concurrently once per module to keep the wall time down.
"""

import os
import queue
import re
import threading
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from graph_fixtures import spawned_arm  # noqa: E402
from common.pythonpath import child_pythonpath  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]

N = 4
DT_NS = 10_000_000    # 100 Hz default control rate: stamps are k * dt_ns
SEGMENTS = [f"segment_{i:02d}" for i in range(1, N + 1)]


def _env(arm):
    env = {**os.environ, **arm.env, "ROS2LITE_NO_DELEGATE": "1"}
    env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
    return env


def _popen(arm, *argv, **kw):
    return subprocess.Popen([sys.executable, "-m", "ros2lite", *argv], cwd=ROOT, env=_env(arm),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _run(arm, *argv, timeout=60):
    p = _popen(arm, *argv)
    out, err = p.communicate(timeout=timeout)
    return p.returncode, out, err


QUERIES = {
    "node_list": ("node", "list"),
    "topic_list": ("topic", "list", "-t"),
    "echo": ("topic", "echo", "/arm/segment_02/state", "--once"),
    "param_get": ("param", "get", "/arm/segment_02", "k_w"),
    "param_get_bare": ("param", "get", "arm/segment_02", "k_v", "--hide-type"),
    "param_dump": ("param", "dump", "/arm/segment_03"),
    "topic_info": ("topic", "info", "/arm/segment_01/state"),
    "service_list": ("service", "list", "-t"),
    "node_info": ("node", "info", "/arm/beam_simulator"),
    "unknown_topic": ("topic", "info", "/arm/no_such_topic"),
    "unknown_node": ("node", "info", "/arm/segment_99"),
    "param_unknown_node": ("param", "get", "/arm/segment_99", "k_w"),
    "echo_bad_type": ("topic", "echo", "/arm/segment_01/state", "no_pkg/msg/Nothing", "--once"),
    "echo_best_effort": ("topic", "echo", "/arm/segment_04/state", "sensor_msgs/msg/JointState",
                         "--once", "--qos-reliability", "best_effort", "--field", "header.stamp"),
    "param_list": ("param", "list", "/arm/segment_02"),
    "param_describe": ("param", "describe", "/arm/segment_02", "k_w", "neighbour_timeout_s"),
    "param_set_read_only": ("param", "set", "/arm/segment_02", "neighbour_timeout_s", "0.5"),
    "param_set_undeclared": ("param", "set", "/arm/segment_02", "no_such_gain", "1.0"),
    "param_describe_undeclared": ("param", "describe", "/arm/segment_02", "k_w", "no_such_gain"),
}


@pytest.fixture(scope="module")
def arm():
    with spawned_arm(n=N, mode="realtime", duration=0) as handle:
        assert handle.proc.poll() is None, handle.output()
        yield handle


@pytest.fixture(scope="module")
def results(arm):
    """Run every read-only query, a few at a time (2 cores), and keep (rc, stdout, stderr)."""
    out = {}
    names = list(QUERIES)
    for i in range(0, len(names), 4):
        procs = {k: _popen(arm, *QUERIES[k]) for k in names[i:i + 4]}
        for k, p in procs.items():
            o, e = p.communicate(timeout=90)
            out[k] = (p.returncode, o, e)
    return out


def _ok(res):
    rc, out, err = res
    assert rc == 0, (out, err)
    assert "Traceback" not in err, err
    return out


def test_node_list_is_exactly_the_arm(results):
    lines = _ok(results["node_list"]).splitlines()
    assert lines == sorted(lines)
    assert set(lines) == {"/arm/beam_simulator", "/arm/recorder"} | {f"/arm/{s}" for s in SEGMENTS}


def test_topic_list_shows_the_contract_types(results):
    listed = {}
    for line in _ok(results["topic_list"]).splitlines():
        m = re.fullmatch(r"(\S+) \[(.+)\]", line)
        assert m, line
        listed[m.group(1)] = m.group(2)
    want = {"/clock": "rosgraph_msgs/msg/Clock",
            "/arm/beam_marker": "visualization_msgs/msg/Marker"}
    for s in SEGMENTS:
        for t in ("sensor", "state", "command"):
            want[f"/arm/{s}/{t}"] = "sensor_msgs/msg/JointState"
    assert {k: listed.get(k) for k in want} == want
    assert listed["/rosout"] == "rcl_interfaces/msg/Log"


def test_echo_once_prints_one_yaml_state(results):
    out = _ok(results["echo"])
    assert out.endswith("---\n") and out.count("---\n") == 1
    msg = yaml.safe_load(out[: -len("---\n")])
    assert list(msg) == ["header", "name", "position", "velocity", "effort"]
    assert msg["name"] == ["segment_02"]
    assert len(msg["position"]) == 1 and isinstance(msg["position"][0], float)
    assert len(msg["velocity"]) == 1 and isinstance(msg["velocity"][0], float)
    stamp_ns = msg["header"]["stamp"]["sec"] * 1_000_000_000 + msg["header"]["stamp"]["nanosec"]
    assert stamp_ns > 0 and stamp_ns % DT_NS == 0   # stamp = k * dt_ns (GRAPH.md)


def test_param_get_returns_the_gain_file_values(arm, results):
    params = yaml.safe_load((arm.gains_dir / "segment_02.yaml").read_text())
    params = params["/arm/segment_02"]["ros__parameters"]
    out = _ok(results["param_get"]).strip()
    m = re.fullmatch(r"Double values are: array\('d', \[(.*)\]\)", out)
    assert m, out
    assert [float(x) for x in m.group(1).split(",")] == params["k_w"]
    hidden = _ok(results["param_get_bare"]).strip()
    assert hidden == f"array('d', {params['k_v']!r})"


def test_param_list_names_the_gain_parameters(results):
    lines = _ok(results["param_list"]).splitlines()
    assert lines == sorted(lines) and all(line.startswith("  ") for line in lines)
    assert {"  k_w", "  k_v", "  segment_index", "  n_segments", "  use_sim_time"} <= set(lines)


def test_echo_with_explicit_type_qos_and_field(results):
    out = _ok(results["echo_best_effort"])
    assert out.endswith("\n---\n") and out.count("---") == 1
    stamp = yaml.safe_load(out[: -len("---\n")])
    assert set(stamp) == {"sec", "nanosec"} and stamp["nanosec"] % DT_NS == 0


def test_param_dump_is_a_loadable_parameter_file(arm, results):
    dumped = yaml.safe_load(_ok(results["param_dump"]))
    params = yaml.safe_load((arm.gains_dir / "segment_03.yaml").read_text())
    want = params["/arm/segment_03"]["ros__parameters"]
    got = dumped["/arm/segment_03"]["ros__parameters"]
    for key in ("k_w", "k_v", "segment_index", "n_segments"):
        assert got[key] == want[key], key


def test_topic_and_node_info(results):
    out = _ok(results["topic_info"]).splitlines()
    assert out[0] == "Type: sensor_msgs/msg/JointState"
    assert out[1] == "Publisher count: 1"
    # segment 1's neighbour (2) and the simulator's bag recorder subscribe to its state
    assert re.fullmatch(r"Subscription count: \d+", out[2]) and int(out[2].split()[-1]) >= 1
    info = _ok(results["node_info"])
    assert info.startswith("/arm/beam_simulator\n  Subscribers:\n")
    assert "    /arm/beam_simulator/kick: std_srvs/srv/Trigger\n" in info
    assert "    /clock: rosgraph_msgs/msg/Clock\n" in info
    services = _ok(results["service_list"]).splitlines()
    assert "/arm/beam_simulator/kick [std_srvs/srv/Trigger]" in services
    assert "/arm/beam_simulator/reset [std_srvs/srv/Trigger]" in services


@pytest.mark.parametrize("key,message", [
    ("unknown_topic", "Unknown topic '/arm/no_such_topic'"),
    ("unknown_node", "Unable to find node '/arm/segment_99'"),
    ("param_unknown_node", "Node not found"),
    ("echo_bad_type", "The passed message type is invalid"),
])
def test_errors_as_ros2cli(results, key, message):
    rc, out, err = results[key]
    assert rc == 1
    assert err.strip() == message
    assert out == ""


def test_param_describe_prints_the_schema_as_ros2cli(results):
    from arm.node_params import SEGMENT_PARAMS
    from synthesis.gains import PARAM_DESCRIPTIONS
    p = next(q for q in SEGMENT_PARAMS if q.name == "neighbour_timeout_s")
    out = _ok(results["param_describe"]).splitlines()
    assert out[0] == "Parameter name: k_w" and out[1] == "  Type: double array"
    assert out[2] == f"  Description: {PARAM_DESCRIPTIONS['k_w']}"
    assert out[3:5] == ["  Constraints:", "    Read only: true"]
    i = out.index("Parameter name: neighbour_timeout_s")
    assert out[i + 1] == "  Type: double" and out[i + 2] == f"  Description: {p.description}"
    assert f"    Additional constraints: {p.constraint()}" in out[i:]


def test_a_run_until_stopped_has_its_daemon_warm(arm):
    """--duration 0 starts the ros2 daemon of the export lines' environment once the graph is up, so
    the first listing from a second shell is answered from a settled view."""
    rc, out, err = _daemon_status_when_up(arm)
    assert rc == 0 and out.startswith("The daemon is running"), (rc, out, err)


def _daemon_status_when_up(arm, within_s=60.0):
    """``ros2 daemon status`` until it says running (the spawner starts the daemon once it has seen
    the graph complete, a moment after the run directory says so), the run ends, or ``within_s``."""
    t0 = time.monotonic()
    while True:
        rc, out, err = _run(arm, "daemon", "status")
        if rc == 0 or arm.proc.poll() is not None or time.monotonic() - t0 > within_s:
            return rc, out, err
        time.sleep(0.5)


def test_a_finite_run_with_daemon_has_it_warm_and_stops_it_at_its_end(tmp_path):
    """``--daemon``: a run of finite length (``make demo`` on a terminal gets it by default) starts the
    daemon of its export lines once the graph is complete, says so once the daemon's view has settled
    (so that the next listing does not wait), and stops it when it ends."""
    from ros2lite import daemon
    from ros2lite.discovery import LIST_MIN_S
    with spawned_arm(n=N, duration=600.0, out_dir=tmp_path / "run",
                     extra_args=("--daemon", "--no-bag", "--no-plot")) as other:
        seen = []
        for line in other.proc.stdout:
            seen.append(line)
            if line.startswith("ros2 daemon"):
                break
        assert "ros2 daemon started for the export lines above" in "".join(seen), seen
        # said only once the daemon answers listings: it has been up for the discovery minimum at least
        st = daemon.request("status", daemon.daemon_key(_env(other)), timeout=10.0)
        assert st["ok"] and st["age_s"] >= LIST_MIN_S, st
        rc, out, err = _daemon_status_when_up(other)
        assert rc == 0 and out.startswith("The daemon is running"), (rc, out, err, other.proc.poll())
        rc, out, err = _run(other, "node", "list")
        assert rc == 0 and set(out.split()) >= {f"/arm/{s}" for s in SEGMENTS}, (rc, out, err)
    rc, out, err = _run(other, "daemon", "status")
    assert rc == 1 and "not running" in out, (rc, out, err)


def test_a_failed_param_set_exits_non_zero(results):
    rc, out, err = results["param_set_read_only"]
    assert rc == 1 and out == "" and err.startswith("Setting parameter failed"), (rc, out, err)


def test_a_set_of_an_undeclared_parameter_names_it_and_exits_non_zero(results):
    rc, out, err = results["param_set_undeclared"]
    assert rc == 1 and out == "" and err.startswith("Setting parameter failed"), (rc, out, err)
    assert "'no_such_gain'" in err and "[]" not in err, err


def test_describe_shows_the_declared_and_names_the_undeclared(results):
    """rclpy's service answers nothing when one name is undeclared (ros2cli prints nothing, exit 0):
    the declared parameter is still described, the other named on stderr, exit 1."""
    rc, out, err = results["param_describe_undeclared"]
    assert rc == 1 and out.splitlines()[0] == "Parameter name: k_w", (rc, out, err)
    assert "no_such_gain" not in out
    assert err.strip() == "Parameter not declared on /arm/segment_02: no_such_gain", err


def test_hz_reports_a_rate_and_ctrl_c_ends_it(arm):
    p = _popen(arm, "topic", "hz", "/arm/segment_01/state", "--window", "50")
    rate = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        if not line:
            break
        m = re.match(r"average rate: (\d+\.\d{3})$", line.strip())
        if m:
            rate = float(m.group(1))
            stats = p.stdout.readline()
            assert re.fullmatch(r"\tmin: \d+\.\d{3}s max: \d+\.\d{3}s std dev: \d+\.\d{5}s "
                                r"window: \d+\n", stats), stats
            break
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=20)
    assert rate is not None and rate > 0, err
    assert p.returncode == signal.SIGINT and "Traceback" not in err, err  # ros2cli: rc = signal.SIGINT


def test_echo_streams_until_ctrl_c(arm):
    p = _popen(arm, "topic", "echo", "/arm/segment_03/state", "--field", "name")
    first = [p.stdout.readline() for _ in range(2)]
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=20)
    assert first == ["['segment_03']\n", "---\n"], (first, err)
    assert p.returncode == signal.SIGINT and "Traceback" not in err, err  # ros2cli: rc = signal.SIGINT


def test_service_call_kicks_the_arm(arm):
    rc, out, err = _run(arm, "service", "call", "/arm/beam_simulator/kick", "std_srvs/srv/Trigger")
    assert rc == 0, err
    assert "requester: making request: std_srvs.srv.Trigger_Request()\n" in out
    m = re.search(r"response:\nstd_srvs\.srv\.Trigger_Response\(success=(\w+), message='(.*)'\)",
                  out)
    assert m and m.group(1) == "True", out
    assert "kick" in m.group(2)


_LISTENER = textwrap.dedent("""
    import sys
    import threading
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("pub_test_listener")
    node.declare_parameter("volume", 1.0)
    got = []
    def heard(m):
        got.append(m.data)
        print("got", m.data, flush=True)
    node.create_subscription(String, "/ros2lite_test/chatter", heard, 10)
    print("ready", flush=True)
    quit = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.readline(), quit.set()), daemon=True).start()
    # keep serving (messages, then parameter requests) until told to stop
    while not quit.is_set():
        rclpy.spin_once(node, timeout_sec=0.1)
""")


def _listener(arm):
    """The listener process; ``p.lines.get(timeout=...)`` yields its stdout lines."""
    p = subprocess.Popen([sys.executable, "-c", _LISTENER], cwd=ROOT, env=_env(arm),
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    p.lines = queue.Queue()
    threading.Thread(target=lambda: [p.lines.put(line.strip()) for line in p.stdout],
                     daemon=True).start()
    assert p.lines.get(timeout=60) == "ready"
    return p


def _stop(p):
    if p.poll() is None:
        p.stdin.write("quit\n")
        p.stdin.flush()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_pub_once_reaches_a_subscriber_and_param_set_changes_a_node(arm):
    listener = _listener(arm)
    try:
        rc, out, err = _run(arm, "topic", "pub", "--once", "/ros2lite_test/chatter",
                            "std_msgs/msg/String", "{data: 'hello arm'}")
        assert rc == 0, err
        assert "publishing #1: std_msgs.msg.String(data='hello arm')" in out
        assert listener.lines.get(timeout=20) == "got hello arm"
        rc, out, err = _run(arm, "param", "set", "/pub_test_listener", "volume", "2.5")
        assert (rc, out.strip()) == (0, "Set parameter successful"), err
        rc, out, err = _run(arm, "param", "get", "/pub_test_listener", "volume")
        assert (rc, out.strip()) == (0, "Double value is: 2.5"), err
    finally:
        _stop(listener)


def test_pub_times_at_a_rate_then_ctrl_c_of_an_endless_pub(arm):
    listener = _listener(arm)
    try:
        rc, out, err = _run(arm, "topic", "pub", "-t", "3", "-r", "20", "/ros2lite_test/chatter",
                            "std_msgs/msg/String", "data: tick")
        assert rc == 0, err
        assert out.count("publishing #") == 3 and "publishing #3: " in out
        assert [listener.lines.get(timeout=20) for _ in range(3)] == ["got tick"] * 3
    finally:
        _stop(listener)
    p = _popen(arm, "topic", "pub", "-r", "50", "/ros2lite_test/other", "std_msgs/msg/String")
    assert p.stdout.readline().strip() == "publisher: beginning loop"
    first = p.stdout.readline()                     # it is publishing (the pytest timeout bounds the wait)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=20)
    assert p.returncode == signal.SIGINT and "Traceback" not in err, err  # ros2cli: rc = signal.SIGINT
    assert re.match(r"publishing #1: std_msgs\.msg\.String\(data=''\)", first), first + out
