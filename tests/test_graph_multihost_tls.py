"""The arm across three TLS hosts (network namespaces), with strangers in a fourth (plan ``security: tls``).

One shared run (module scope): simulator host; segments 1-5; segments 6-10, lockstep, every process
on Fast DDS TLS over TCP (docs/GRAPH.md "Links between hosts: TLS"), ``--on-rogue log``.
Before any spawner starts, raw packet captures (AF_PACKET, in Python: no tcpdump needed) run on
the switch (every link) and inside host ``a`` (its loopback too: same-host traffic). Once the arm
steps, four strangers in namespace ``x`` connect to every arm port: first one with a certificate of
the plan's CA (the test's own control: it must see the arm, receive a state topic, and be flagged
by the rogue watch) while ``ros2 node list`` runs on host ``a``; once the control has joined, one
with a certificate of another CA, one with none, and a plain UDP participant, while the arm still
runs: they must see no arm node or topic, receive nothing, and the rogue watch must not see them.
(Not from the start: a stranger whose handshakes fail holds the listening ports it reaches, which
delays every later connection to them; availability is not what TLS gives, README "Security
model".)
Skipped with a one-line reason where namespaces cannot be made. A leased domain, written into the plan.
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from graph_fixtures import PY, domain_lease, node_env, synthesized_gains
from spawner.netns import available

ROOT = Path(__file__).resolve().parents[1]
_WHY = available()
pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(400),
              pytest.mark.skipif(bool(_WHY), reason=f"test hosts need network namespaces: {_WHY}")]

# The 10.213.76.0/24 subnet is this module's own (fixed namespace names, one netns module at a
# time); its 76 is not the DDS domain, which the run leases (tls_run) and writes into the plan.
ADDR = {"sim": "10.213.76.1", "a": "10.213.76.2", "b": "10.213.76.3"}
STRANGER_ADDR = "10.213.76.9"
#: At most this long (wall s); the strangers stop when the run has ended (a stop file).
STRANGER_S = 150.0
#: The run goes on until the test has done its part (plan duration 0) and then stops it, so that
#: what the test waits for never races the end of a fixed-length run (1000 and 1600 steps each ran
#: out before the listing or the strangers once beside the other worker of make test under load).
#: At least this many steps must have been taken by then.
MIN_STEPS = 200
#: ros2 node list's spin time on a TLS host, s (8 s found 7 of 12 nodes at load average 36), and the
#: bound on listing again until every node is in it; how long the control stranger may take to join.
LIST_S = 12.0
LIST_BOUND_S = 90.0
JOIN_S = 30.0
#: How long the three strangers that must fail are left against the running arm, wall s: a
#: stranger whose handshake fails pauses 5 s (Fast DDS 2.14.5), so each tries every arm port it
#: reaches several times.
EXPOSE_S = 20.0
#: Bytes of the arm's traffic that plain RTPS carries in clear: topic and node names.
MARKERS = [b"segment_07", b"rt/arm/", b"beam_simulator"]
CONTROL_MARK = b"softarm-capture-control segment_07"
ARM_NODES = sorted([f"/arm/segment_{i:02d}" for i in range(1, 11)] + ["/arm/beam_simulator", "/arm/recorder"])

CAPTURE = r'''
import json, signal, socket, struct, sys
out, hosts, markers = sys.argv[1], set(sys.argv[2].split(",")), [m.encode() for m in sys.argv[3].split(",")]
s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(0x0003))   # every frame, every interface
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
s.settimeout(0.2)
c = {"frames": 0, "ipv4": 0, "tcp_from_hosts": 0, "udp_from_hosts": 0, "udp_other": 0, "udp_ports_from_hosts": [],
     "marker_hits_from_hosts": {m.decode(): 0 for m in markers}, "marker_hits_other": {m.decode(): 0 for m in markers},
     "ipv6_udp": 0, "tls_records_from_hosts": 0}
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
print("ready", flush=True)
while not stop:
    try:
        f = s.recv(65535)
    except socket.timeout:
        continue
    except InterruptedError:
        continue
    c["frames"] += 1
    if len(f) < 34:
        continue
    etype = struct.unpack("!H", f[12:14])[0]
    if etype == 0x86DD and len(f) > 20 and f[20] == 17:
        c["ipv6_udp"] += 1
        continue
    if etype != 0x0800:
        continue
    c["ipv4"] += 1
    ip = f[14:]
    ihl = (ip[0] & 0x0F) * 4
    proto, src = ip[9], socket.inet_ntoa(ip[12:16])
    payload = ip[ihl:]
    mine = src in hosts
    if proto == 6 and mine:
        c["tcp_from_hosts"] += 1
        off = (payload[12] >> 4) * 4 if len(payload) > 12 else 0
        if payload[off:off + 1] == b"\x17":          # a TLS application-data record starts here
            c["tls_records_from_hosts"] += 1
    if proto == 17:
        if mine:
            c["udp_from_hosts"] += 1
            if len(c["udp_ports_from_hosts"]) < 20:
                c["udp_ports_from_hosts"].append(struct.unpack("!HH", payload[:4]))
        else:
            c["udp_other"] += 1
    for m in markers if proto in (6, 17) else ():      # not ICMP: it quotes the datagram it answers
        if m in payload:
            c["marker_hits_from_hosts" if mine else "marker_hits_other"][m.decode()] += 1
json.dump(c, open(out, "w"))
'''

STRANGER = r'''
import json, sys, time
import rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from soft_arm.qos import STEP_QOS
import os
name, secs, stop_file = sys.argv[1], float(sys.argv[2]), sys.argv[3]
rclpy.init()
node = Node(name)
got = []
node.create_subscription(JointState, "/arm/segment_07/state", lambda m: got.append(1), qos_profile_sensor_data)
pub = node.create_publisher(JointState, "/arm/segment_03/command", STEP_QOS)
m = JointState()
m.name = ["stranger"]            # malformed for the arm (never applied): the graph alone tells it is there
m.effort = [50.0]
nodes, topics, gid = set(), set(), ""
t_end = time.monotonic() + secs
first, joined = None, False
while time.monotonic() < t_end and not os.path.exists(stop_file):
    pub.publish(m)
    rclpy.spin_once(node, timeout_sec=0.05)
    if not gid:
        gid = next((bytes(i.endpoint_gid).hex() for i in node.get_publishers_info_by_topic("/arm/segment_03/command")
                    if i.node_name == name), "")
    nodes |= {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces() if ns.startswith("/arm")}
    own = ("/arm/segment_03/command", "/arm/segment_07/state")
    topics |= {t for t, _ in node.get_topic_names_and_types() if t.startswith("/arm/") and t not in own}
    if got and first is None:
        first = secs - (t_end - time.monotonic())
    if not joined and first is not None and gid and {"/arm/beam_simulator", "/arm/segment_07"} <= nodes:
        print("joined", flush=True)          # the test starts the other strangers then
        joined = True
print(json.dumps({"name": name, "gid": gid, "nodes": sorted(nodes), "topics": sorted(topics), "samples": len(got),
                  "first_sample_s": first}), flush=True)
node.destroy_node()
rclpy.shutdown()
'''


def _plan(tmp_path, domain, gains, certs, digest):
    d = {"n": 10, "hosts": {"sim": {"address": ADDR["sim"], "simulator": True, "recorder": True},
                            "a": {"address": ADDR["a"], "segments": "1-5"},
                            "b": {"address": ADDR["b"], "segments": "6-10", "tls_port": 27300}},
         "domain_id": domain, "gains": str(gains), "duration": 0,
         "start_timeout": 90.0, "host_lost_timeout": 30.0,
         "security": "tls",
         "certs": str(certs),
         "ca_sha256": digest}
    f = tmp_path / "plan.yaml"
    f.write_text(yaml.safe_dump(d, sort_keys=False))
    return f


def _stranger_envs(tmp_path, plan, certs: Path, foreign: Path) -> dict:
    """The four strangers' environments (profiles written under tmp_path/strangers)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from soft_arm.dds import client_env, profile_xml, tls_profile_xml
    from spawner.tls import all_listeners, issue, openssl_conf_text, strip_env, write_host_files
    d = tmp_path / "strangers"
    (d / "ok").mkdir(parents=True)
    ca_key = serialization.load_pem_private_key((certs / "ca" / "ca.key").read_bytes(), None)
    ca = x509.load_pem_x509_certificate((certs / "ca" / "ca.pem").read_bytes())
    write_host_files(d / "ok", ca, *issue(ca_key, ca, "x", STRANGER_ADDR, 1.0))
    conf = d / "openssl.cnf"
    conf.write_text(openssl_conf_text())
    peers = all_listeners(plan)
    domain = plan.domain_id
    envs = {}
    for name, cdir, with_cert in (("stranger_ok", d / "ok", True), ("stranger_foreign", foreign / "a", True),
                                  ("stranger_nocert", certs / "a", False)):
        xml = d / f"{name}.xml"
        xml.write_text(tls_profile_xml(domain, address=STRANGER_ADDR, listen_port=None, peers=peers,
                                       cert=(cdir / "cert.pem") if with_cert else None,
                                       key=(cdir / "key.pem") if with_cert else None, ca=cdir / "ca.pem"))
        envs[name] = strip_env(node_env({**client_env(xml, domain), "OPENSSL_CONF": str(conf)}))
    # A plain participant as the arm would be without TLS: UDP to every host address.
    xml = d / "stranger_udp.xml"
    xml.write_text(profile_xml(domain, 24, address=STRANGER_ADDR, peers=list(ADDR.values()), shared_memory=False))
    envs["stranger_udp"] = strip_env(node_env(client_env(xml, domain)))
    return envs


def _wait_line(p, want: str, timeout: float) -> bool:
    """Read ``p.stdout`` until a line ``want`` (True) or ``timeout`` s or its end (False)."""
    import select
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        ready, _, _ = select.select([p.stdout], [], [], max(0.0, t_end - time.monotonic()))
        if not ready:
            break
        line = p.stdout.readline()
        if not line:
            return False
        if line.strip() == want:
            return True
    return False


def _stop_strangers_at_the_end(out: Path, stop_file: Path, timeout=300.0) -> None:
    """Touch the strangers' stop file once the segment hosts have ended (the run is over).

    Not later: the recorder takes what is still in flight until nothing has come for 2 s, and the
    control stranger publishes every 50 ms until it stops.
    """
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and not all((out / h / "host_summary.json").exists() for h in ("a", "b")):
        time.sleep(0.2)
    stop_file.touch()


def _wait_started(out: Path, timeout=150.0) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if (out / "sim" / "started.json").exists():
            return True
        time.sleep(0.2)
    return False


@pytest.fixture(scope="module")
def tls_run(tmp_path_factory):
    """The shared run, on a domain leased for it (released once the run has ended: the tests read its results)."""
    with domain_lease() as domain:
        return _tls_run(tmp_path_factory, domain)


def _tls_run(tmp_path_factory, domain):
    from spawner.netns import run_plan
    from spawner.plan import read_plan
    from spawner.tls import make_certs
    tmp = tmp_path_factory.mktemp("tls_hosts")
    gains = synthesized_gains(10)
    first = _plan(tmp, domain, gains, tmp / "certs", "0" * 64)
    digest = make_certs(read_plan(first), tmp / "certs")
    make_certs(read_plan(first), tmp / "foreign")
    plan_file = _plan(tmp, domain, gains, tmp / "certs", digest)
    plan = read_plan(plan_file)
    envs = _stranger_envs(tmp, plan, tmp / "certs", tmp / "foreign")
    out = tmp / "run"
    out.mkdir()
    res = {"strangers": {}, "node_list": None}
    caps, strangers = {}, {}

    def on_created(hosts):
        for where in ("sw", "a"):
            argv = [PY, "-c", CAPTURE, str(tmp / f"capture_{where}.json"), ",".join(ADDR.values()), ",".join(
                m.decode() for m in MARKERS + [CONTROL_MARK])]
            ns = hosts.sw if where == "sw" else hosts.ns("a")
            caps[where] = subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=subprocess.PIPE, text=True)
            assert caps[where].stdout.readline().strip() == "ready"

    def start_stranger(hosts, name):
        strangers[name] = subprocess.Popen(hosts.exec_argv("x", [PY, "-c", STRANGER, name, str(STRANGER_S),
                                                                 str(tmp / "strangers_stop")]),
                                           env=envs[name], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                           cwd=ROOT)

    def during(hosts, procs):
        # The capture's own control: a datagram with a marker, from the stranger's namespace.
        subprocess.run(hosts.exec_argv("x", [PY, "-c", "import socket,sys; socket.socket(socket.AF_INET, "
                                             "socket.SOCK_DGRAM).sendto(sys.argv[1].encode(), (sys.argv[2], 9))",
                                             CONTROL_MARK.decode(), ADDR["b"]]), check=True)
        res["started"] = _wait_started(out)
        # The arm's own TCP links as the kernel sized them, before any stranger or tool connects.
        res["ss"] = {h: subprocess.run(hosts.exec_argv(h, ["ss", "-tmnH", "state", "established"]), capture_output=True,
                                       text=True, timeout=30).stdout for h in ADDR}
        if not res["started"]:        # nothing to meet: fail now, not after the strangers' bounds
            res.update(node_list=[], node_lists=0, control_joined=False, rogues_while_running=False)
            return
        # Once the arm is up: the control stranger and ros2 on a TLS host (both need the arm's
        # listening ports), then, once the control has joined, the other strangers. A stranger
        # whose handshakes fail holds the listening ports it reaches (no handshake timeout in Fast
        # DDS 2.14.5, one handshake at a time per port: docs/GRAPH.md "Links between hosts: TLS");
        # started with the arm, they delayed its first step to 24 s and once kept it from starting.
        start_stranger(hosts, "stranger_ok")
        env = node_env(json.loads((out / "a" / "spawn.json").read_text())["env"])
        t_list = time.monotonic() + LIST_BOUND_S
        while True:     # a fresh listing each time, until every node of the arm is in one
            r = subprocess.run(hosts.exec_argv("a", [PY, "-m", "ros2lite", "node", "list", "--no-daemon",
                                                     "--spin-time", str(LIST_S)]), env=env, capture_output=True,
                               text=True, timeout=120, cwd=ROOT)
            res["node_list"] = sorted(x.strip() for x in r.stdout.splitlines() if x.strip().startswith("/arm/"))
            res["node_lists"] = res.get("node_lists", 0) + 1
            if set(ARM_NODES) <= set(res["node_list"]) or time.monotonic() > t_list:
                break
        res["control_joined"] = _wait_line(strangers["stranger_ok"], "joined", JOIN_S)
        for name in ("stranger_foreign", "stranger_nocert", "stranger_udp"):
            start_stranger(hosts, name)
        # They must meet the running arm: its run has not ended (the simulator writes its summary at the end).
        res["rogues_while_running"] = not (out / "sim" / "summary.json").exists()
        threading.Thread(target=_stop_strangers_at_the_end, args=(out, tmp / "strangers_stop"), daemon=True).start()
        time.sleep(EXPOSE_S)
        res["rogues_while_running"] &= not (out / "sim" / "summary.json").exists()
        procs["sim"].send_signal(signal.SIGINT)      # the end of the run: the segment hosts follow

    def on_finished(hosts):
        (tmp / "strangers_stop").touch()          # the run has ended: the strangers report
        for name, p in strangers.items():
            o, e = p.communicate(timeout=90)
            res["strangers"][name] = (p.returncode, o, e[-1500:])
        for p in caps.values():
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=30)

    try:
        # Lockstep waits generous enough for a loaded machine: a lockstep run only slows down while
        # a link stalls, and the subject here is who may join, not timing (measured: a neighbour's
        # state 1 s late at step 8 with the captures and strangers running; beside a CPU hog and
        # other work a 5 s neighbour timeout switched rows and the run left the offline loop).
        # No ros2 daemon on the hosts (a run until stopped starts one): one more TLS client on every
        # port while the arm starts; with them the arm once never started stepping.
        r = run_plan(plan_file, out, order=["a", "b", "sim"],
                     spawn_args=["--skip-check", "--no-plot", "--no-daemon", "--on-rogue", "log",
                                 "--neighbour-timeout", "20", "--command-timeout", "40"],
                     extra_hosts=[("x", STRANGER_ADDR)], on_created=on_created, on_running=during,
                     on_finished=on_finished)
    finally:
        for p in list(caps.values()) + list(strangers.values()):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                p.wait(timeout=30)
    res["run"] = r
    for where in caps:
        res[f"capture_{where}"] = json.loads((tmp / f"capture_{where}.json").read_text())
    return tmp, out, gains, res


def test_three_tls_hosts_lockstep_equals_offline(tls_run):
    from sim.params import ModelSpec
    from sim.simulate import simulate
    from synthesis.gains import read_gain_dir
    tmp, out, gains, res = tls_run
    r = res["run"]
    assert res["started"], "the simulator host never started stepping"
    assert r["status"] == {"sim": 0, "a": 0, "b": 0}, (r, (out / "a.console.log").read_text()[-2000:])
    assert r["left_running"] == {"sim": 0, "a": 0, "b": 0}, r
    for name in ("sim", "a", "b"):
        assert r["bytes"][name]["from_host"] > 100_000 and r["bytes"][name]["to_host"] > 100_000, r["bytes"]
    z = np.load(out / "sim" / "run.npz")
    K = read_gain_dir(gains, n=10).K
    ref = simulate(ModelSpec(n=10), K, dt=float(z["dt"]), T=z["u"].shape[0] * float(z["dt"]))
    steps = z["u"].shape[0]
    assert steps >= MIN_STEPS, steps
    assert float(np.max(np.abs(z["x"] - ref.x))) <= 1e-9 * float(np.max(np.abs(ref.x)))
    s = json.loads((out / "sim" / "summary.json").read_text())
    assert s["status"] == "completed" and s["missing_commands"] == 0 and s["mode_switches"] == 0, s
    rec = json.loads((out / "sim" / "recorder.json").read_text())
    # The default bag records no command topic: the control stranger's samples are not in it.
    assert rec["total_gaps"] == 0 and rec["received"]["/arm/joint_states"] == steps + 1, rec
    # Every process had its own TLS profile and OpenSSL config, on its port by role.
    prof = (out / "b" / "tls" / "segment_06.xml").read_text()
    assert "<port>27300</port>" in prof and "udpv4" not in prof.lower()
    assert (out / "b" / "tls" / "segment_06.cnf").read_text().count("VerifyMode = Peer,Require") == 1
    assert json.loads((out / "b" / "host_summary.json").read_text())["security"] == "tls"
    env = json.loads((out / "a" / "spawn.json").read_text())["env"]
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("/tls/client.xml") and env["OPENSSL_CONF"].endswith(".cnf")
    assert "<listening_ports>" not in (out / "a" / "fastdds.xml").read_text()


def _socket_buffers(ss_text: str) -> list:
    """(local, peer, rb, tb) of each connection in ``ss -tmnH`` output (skmem's receive and send buffer, bytes)."""
    import re
    out, cur = [], None
    for line in ss_text.splitlines():
        m = re.search(r"skmem:\(([^)]*)\)", line)
        if m and cur is not None:
            f = dict(re.findall(r"([a-z]+)(\d+)", m.group(1)))
            out.append((*cur, int(f["rb"]), int(f["tb"])))
            cur = None
        elif line.split() and not m:
            parts = line.split()
            cur = (parts[-2], parts[-1])
    return out


def test_every_tls_link_has_the_socket_buffers_its_profile_asks(tls_run):
    """Fast DDS 2.14.5 fixes its TCP buffers at 128 KiB unless the profile asks (soft_arm.dds.TLS_SOCKET_BUFFER_BYTES):
    with those a start's discovery burst once stalled the simulator's I/O thread for good."""
    from soft_arm.dds import TLS_SOCKET_BUFFER_BYTES
    _, _, _, res = tls_run
    for h, text in res["ss"].items():
        links = [b for b in _socket_buffers(text) if b[0].rsplit(":", 1)[0] in ADDR.values()]
        assert len(links) >= 3, (h, text[:2000])
        small = [b for b in links if min(b[2], b[3]) < TLS_SOCKET_BUFFER_BYTES]
        assert not small, (h, small)


def test_ros2_on_a_tls_host_sees_the_arm(tls_run):
    _, _, _, res = tls_run
    assert [x for x in res["node_list"] if x in ARM_NODES] == ARM_NODES, (res["node_lists"], res["node_list"])


def test_only_a_certificate_of_the_plans_ca_joins(tls_run):
    _, out, _, res = tls_run
    st = {}
    for name, (rc, o, e) in res["strangers"].items():
        assert rc == 0, (name, e)
        # Its report line; Fast DDS logs to the same stdout, also after it (a failed handshake
        # at the stranger's shutdown: "[RTCP_TLS Error] Handshake failed: ...").
        st[name] = json.loads(next(x for x in reversed(o.splitlines()) if x.startswith('{"name": ')))
    ok = st["stranger_ok"]
    assert res["control_joined"] and res["rogues_while_running"], res
    # The control: a certificate of the plan's CA sees the arm and receives its state ...
    assert "/arm/beam_simulator" in ok["nodes"] and "/arm/segment_07" in ok["nodes"], ok
    assert ok["samples"] > 0, ok
    # ... and the others see nothing and receive nothing.
    for name in ("stranger_foreign", "stranger_nocert", "stranger_udp"):
        assert st[name]["nodes"] == [] and st[name]["topics"] == [] and st[name]["samples"] == 0, st[name]
    # The rogue watch saw the control's publisher on the command topic, and no one else.
    s = json.loads((out / "sim" / "summary.json").read_text())
    # (Its node name may not have arrived yet when the watch first saw the writer: the GID names it.)
    assert ok["gid"] and [r["gid"] for r in s["rogue_publishers"]] == [ok["gid"]], (ok, s["rogue_publishers"])
    for name in ("stranger_foreign", "stranger_nocert", "stranger_udp"):
        assert st[name]["gid"] not in [r["gid"] for r in s["rogue_publishers"]]


def test_the_links_carry_no_udp_and_no_clear_text(tls_run):
    _, _, _, res = tls_run
    for where in ("sw", "a"):
        c = res[f"capture_{where}"]
        # The capture works: it saw the hosts' TCP, TLS records among it ...
        assert c["tcp_from_hosts"] > 1000 and c["tls_records_from_hosts"] > 100, (where, c)
        # ... no UDP from any host, and none of the names plain RTPS carries in clear.
        assert c["udp_from_hosts"] == 0, (where, c)
        assert all(v == 0 for v in c["marker_hits_from_hosts"].values()), (where, c)
    # The switch saw the control datagram from the stranger's namespace (the parser finds a marker).
    c = res["capture_sw"]
    assert c["marker_hits_other"][CONTROL_MARK.decode()] >= 1 and c["udp_other"] >= 1, c
