"""The live graph: decentralisation, loopback-only sockets, the package builds with colcon."""

import json
import os
import shutil
import subprocess
import textwrap
from pathlib import Path

import pytest

from graph_fixtures import PY, ROOT, node_env, spawned_arm

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]

N = 10
INFRA = {"/rosout", "/parameter_events", "/clock"}
NODE_SERVICES = ("describe_parameters", "get_parameter_types", "get_parameters", "get_type_description",
                 "list_parameters", "set_parameters", "set_parameters_atomically")

QUERY = textwrap.dedent("""
    import json, sys, time
    import rclpy
    rclpy.init()
    node = rclpy.create_node("graph_probe", namespace="/probe")
    n = int(sys.argv[1])
    names = [f"segment_{i:02d}" for i in range(1, n + 1)] + ["beam_simulator"]
    SERVICES = sys.argv[2].split(",")
    out = {}

    def lists(nm):
        return (node.get_subscriber_names_and_types_by_node(nm, "/arm"),
                node.get_publisher_names_and_types_by_node(nm, "/arm"),
                node.get_service_names_and_types_by_node(nm, "/arm"))

    def discovered(nm):
        # Wait for discovery to bring in what the test expects (it then checks the lists exactly;
        # an endpoint that never comes fails there, after the deadline).
        subs, pubs, srvs = ({t for t, _ in x} for x in lists(nm))
        me = f"/arm/{nm}"
        if nm == "beam_simulator":
            need_s = {f"/arm/segment_{j:02d}/command" for j in range(1, n + 1)} | {"/diagnostics"}
            need_p = ({f"/arm/segment_{j:02d}/sensor" for j in range(1, n + 1)}
                      | {"/clock", "/arm/beam_marker", "/arm/applied_commands", "/arm/roster"})
            need_v = {f"{me}/reset", f"{me}/kick"}
        else:
            i = int(nm.split("_")[1])
            need_s = ({f"{me}/sensor", "/arm/run_state", "/arm/roster"}
                      | {f"/arm/segment_{j:02d}/state" for j in (i - 1, i + 1) if 1 <= j <= n})
            need_p = {f"{me}/state", f"{me}/command", "/diagnostics"}
            need_v = {f"{me}/{s}" for s in SERVICES}
        return need_s <= subs and need_p <= pubs and need_v <= srvs

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.2)
        have = {nm for nm, ns in node.get_node_names_and_namespaces() if ns == "/arm"}
        if set(names) <= have and all(discovered(nm) for nm in names):
            break
    for nm in names:
        subs, pubs, srvs = lists(nm)
        out[nm] = {"subs": sorted(t for t, _ in subs), "pubs": sorted(t for t, _ in pubs),
                   "types": sorted({ty for _, tys in subs + pubs for ty in tys}),
                   "srvs": sorted(s for s, _ in srvs)}
    # The gains are read-only parameters.
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    pc = AsyncParameterClient(node, "/arm/segment_03")
    pc.wait_for_services(timeout_sec=10)
    f = pc.set_parameters([Parameter("k_w", value=[0.0, 0.0, 0.0])])
    rclpy.spin_until_future_complete(node, f, timeout_sec=10)
    r = f.result().results[0]
    g = pc.get_parameters(["k_w", "segment_index"])
    rclpy.spin_until_future_complete(node, g, timeout_sec=10)
    vals = g.result().values
    out["set_k_w"] = {"successful": r.successful, "reason": r.reason,
                      "k_w": list(vals[0].double_array_value), "segment_index": vals[1].integer_value}
    print(json.dumps(out))
""")


def _udp_addresses(pids):
    """(pid, local IP) of every UDP socket the processes hold, read from /proc (no `ss` needed)."""
    inodes = {}
    for pid in pids:
        fd_dir = f"/proc/{pid}/fd"
        for fd in os.listdir(fd_dir):
            try:
                link = os.readlink(f"{fd_dir}/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes[link[8:-1]] = pid
    out = []
    for table, v6 in (("/proc/net/udp", False), ("/proc/net/udp6", True)):
        try:
            rows = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if f[9] in inodes:
                hexip = f[1].split(":")[0]
                if v6:
                    ip = "::1" if hexip == "00000000000000000000000001000000" else hexip
                else:
                    ip = ".".join(str(int(hexip[i:i + 2], 16)) for i in (6, 4, 2, 0))
                out.append((inodes[f[9]], ip))
    return out


def _own(topics):
    return {t for t in topics if t not in INFRA}


def test_each_segment_talks_only_to_its_neighbours_and_stays_on_loopback():
    with spawned_arm(n=N, duration=0, extra_args=("--no-bag", "--no-plot")) as arm:
        r = subprocess.run([PY, "-c", QUERY, str(N), ",".join(NODE_SERVICES)], env=node_env(arm.env),
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        graph = json.loads(r.stdout)
        pids = [p for p in arm.spawn_state()["pids"].values() if p]
        bound = _udp_addresses(pids)
    for i in range(1, N + 1):
        me = f"/arm/segment_{i:02d}"
        nb = [j for j in (i - 1, i + 1) if 1 <= j <= N]
        g = graph[f"segment_{i:02d}"]
        # Its sensor, its neighbours' states, the run state (the simulator host's signs of life) and
        # the roster (who may publish on the topics it reads).
        assert _own(g["subs"]) == ({f"{me}/sensor", "/arm/run_state", "/arm/roster"}
                                   | {f"/arm/segment_{j:02d}/state" for j in nb}), g
        assert _own(g["pubs"]) == {f"{me}/state", f"{me}/command", "/diagnostics"}, g
        assert set(g["types"]) <= {"rcl_interfaces/msg/Log", "rcl_interfaces/msg/ParameterEvent",
                                   "sensor_msgs/msg/JointState", "rosgraph_msgs/msg/Clock",
                                   "std_msgs/msg/String", "diagnostic_msgs/msg/DiagnosticArray"}, g["types"]
        # Services: only ROS's own per-node services (parameters, type description).
        assert set(g["srvs"]) == {f"{me}/{s}" for s in NODE_SERVICES}, g["srvs"]
    ro = graph.pop("set_k_w")
    assert not ro["successful"] and "read-only" in ro["reason"].lower(), ro
    assert ro["segment_index"] == 3 and any(v != 0.0 for v in ro["k_w"])
    sim = graph["beam_simulator"]
    assert ({f"/arm/segment_{i:02d}/sensor" for i in range(1, N + 1)}
            | {"/clock", "/arm/beam_marker", "/arm/applied_commands", "/arm/roster"} <= set(sim["pubs"]))
    # The commands, and the segments' statuses (their results, for segments of other hosts).
    assert {f"/arm/segment_{i:02d}/command" for i in range(1, N + 1)} | {"/diagnostics"} == _own(sim["subs"])
    assert {"/arm/beam_simulator/reset", "/arm/beam_simulator/kick"} <= set(sim["srvs"])
    # DDS on loopback: every UDP socket of every graph process is bound to 127.0.0.1.
    assert len(bound) >= 2 * len(pids), bound
    for pid, addr in bound:
        assert addr == "127.0.0.1", (pid, addr)


def test_segment_node_imports_neither_scipy_nor_cvxpy():
    code = ("import sys; import soft_arm.segment_node; "
            "print(','.join(m for m in ('scipy', 'cvxpy') if m in sys.modules))")
    r = subprocess.run([PY, "-c", code], env=node_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def test_colcon_build_of_a_copy(tmp_path):
    colcon = Path(PY).parent / "colcon"
    ws = tmp_path / "ws"
    shutil.copytree(ROOT / "ros2_ws" / "src", ws / "src",
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    env = dict(os.environ, PATH=f"{Path(PY).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    r = subprocess.run([str(colcon), "build"], cwd=ws, env=env, capture_output=True, text=True, timeout=170)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    inst = ws / "install" / "soft_arm"
    for exe in ("segment_node", "beam_simulator"):
        assert (inst / "lib" / "soft_arm" / exe).is_file()
    assert (inst / "share" / "ament_index" / "resource_index" / "packages" / "soft_arm").is_file()
    assert (inst / "share" / "soft_arm" / "package.xml").is_file()
    assert list((inst / "lib").glob("python3*/site-packages/soft_arm/segment_node.py"))
