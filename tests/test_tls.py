"""TLS links of a plan (spawner.tls), without DDS: plan keys, ports by role, the certs verb, the
preflight checks, the profiles and environments. The links themselves: test_graph_multihost_tls.py."""

from __future__ import annotations

import datetime
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from common.errors import PlanError
from spawner.plan import DEFAULT_TLS_PORT, parse_plan, read_plan

ROOT = Path(__file__).resolve().parents[1]
BASE = {"n": 10, "hosts": {"sim": {"address": "10.213.0.1", "simulator": True, "recorder": True},
                           "a": {"address": "10.213.0.2", "segments": "1-5"},
                           "b": {"address": "10.213.0.3", "segments": "6-10", "foxglove": 8765}},
        "security": "tls", "certs": "certs"}


def _doc(**over):
    d = yaml.safe_load(yaml.safe_dump(BASE, sort_keys=False))
    d.update(over)
    return d


def test_security_defaults_to_none_and_tls_keys_parse():
    d = _doc()
    for k in ("security", "certs"):
        d.pop(k)
    p = parse_plan(d, "p.yaml")
    assert p.security == "none" and p.certs is None and p.ca_sha256 is None
    assert all(h.tls_port == DEFAULT_TLS_PORT == 27100 for h in p.hosts)
    p = parse_plan(_doc(ca_sha256="ab" * 32), "dir/p.yaml")
    assert p.security == "tls" and p.certs_dir == Path("dir/certs") and p.ca_sha256 == "ab" * 32
    # certs and ca_sha256 are read with security: none too (switching TLS off is one line).
    assert parse_plan(_doc(security="none", ca_sha256="ab" * 32), "p.yaml").security == "none"


@pytest.mark.parametrize("over, where, words", [
    ({"security": "ssl"}, "security", "must be one of none, tls"),
    ({"certs": None}, "certs", "must be a directory path"),
    ({"ca_sha256": "AB" * 32}, "ca_sha256", "64 lower-case hex digits"),
    ({"ca_sha256": "ab" * 31}, "ca_sha256", "64 lower-case hex digits"),
    ({"shared_memory": True}, "shared_memory", "refused with security: tls"),
    ({"discovery": {"mode": "server"}}, "discovery.mode", "refused with security: tls"),
])
def test_bad_tls_keys_are_one_line_naming_the_key(over, where, words):
    with pytest.raises(PlanError) as e:
        parse_plan(_doc(**over), "p.yaml")
    msg = str(e.value)
    assert msg.startswith(f"p.yaml: {where}: ") and words in msg and "\n" not in msg, msg


def test_tls_needs_certs_and_a_port_range_that_fits():
    d = _doc()
    d.pop("certs")
    with pytest.raises(PlanError, match=r"p.yaml: certs: missing"):
        parse_plan(d, "p.yaml")
    d = _doc()
    d["hosts"]["a"]["tls_port"] = 65533          # 5 segments + clock watch: 65533..65538
    with pytest.raises(PlanError, match=r"hosts.a.tls_port: 65533: .*6 listening ports 65533..65538 pass 65535"):
        parse_plan(d, "p.yaml")
    d["hosts"]["a"]["tls_port"] = 80
    with pytest.raises(PlanError, match=r"hosts.a.tls_port: 80: must be in \[1024, 65535\]"):
        parse_plan(d, "p.yaml")


def test_ports_are_assigned_by_role_from_the_plan():
    from spawner.tls import all_listeners, host_ports
    d = _doc()
    d["hosts"]["a"]["tls_port"] = 28000
    p = parse_plan(d, "p.yaml")
    assert host_ports(p, "sim") == {"beam_simulator": 27100, "recorder": 27101, "clock_watch": 27102}
    assert host_ports(p, "a") == {**{f"segment_{i:02d}": 27999 + i for i in range(1, 6)}, "clock_watch": 28005}
    assert host_ports(p, "b") == {**{f"segment_{i:02d}": 27094 + i for i in range(6, 11)},
                                  "foxglove_bridge": 27105, "clock_watch": 27106}
    assert len(all_listeners(p)) == 3 + 6 + 7 and ("10.213.0.2", 28000) in all_listeners(p)
    # Without a recorder key the simulator host records: it keeps the recorder's port.
    d["hosts"]["sim"].pop("recorder")
    assert host_ports(parse_plan(d, "p.yaml"), "sim") == {"beam_simulator": 27100, "recorder": 27101,
                                                         "clock_watch": 27102}


def test_each_pair_of_listeners_is_connected_from_exactly_one_side():
    from spawner.tls import all_listeners, peers_of
    d = _doc()
    d["hosts"]["a"]["tls_port"] = 27102            # overlapping ranges: equal ports on different hosts
    p = parse_plan(d, "p.yaml")
    every = all_listeners(p)
    assert len(set(every)) == len(every) == 16
    for x in every:
        for y in every:
            if x != y:
                assert (y in peers_of(p, *x)) != (x in peers_of(p, *y)), (x, y)
    # The one that connects: the lower port, or for equal ports the lower address.
    assert ("10.213.0.3", 27102) in peers_of(p, "10.213.0.1", 27102)
    assert ("10.213.0.1", 27102) not in peers_of(p, "10.213.0.3", 27102)
    assert ("10.213.0.1", 27101) in peers_of(p, "10.213.0.3", 27100)
    # A client-only participant (a tool) connects to all.
    assert peers_of(p, "10.213.0.9", None) == every


def _write_plan(tmp_path, **over) -> Path:
    f = tmp_path / "plan.yaml"
    f.write_text(yaml.safe_dump(_doc(**over), sort_keys=False))
    return f


def _certs(tmp_path, plan_file, out="certs"):
    return subprocess.run([sys.executable, "-m", "spawner", "certs", "--plan", str(plan_file), "--out",
                           str(tmp_path / out)], capture_output=True, text=True, cwd=ROOT)


def test_certs_verb_makes_a_ca_and_host_files_and_never_overwrites(tmp_path):
    from cryptography import x509
    plan_file = _write_plan(tmp_path)
    r = _certs(tmp_path, plan_file)
    assert r.returncode == 0, r.stderr
    digest = r.stdout.strip().splitlines()[-1].removeprefix("ca_sha256: ")
    d = tmp_path / "certs"
    assert sorted(p.name for p in d.iterdir()) == ["a", "b", "ca", "sim"]
    assert sorted(p.name for p in (d / "a").iterdir()) == ["ca.pem", "cert.pem", "key.pem"]
    assert not (d / "a" / "ca.key").exists()
    for f in (d / "ca" / "ca.key", d / "a" / "key.pem", d / "sim" / "key.pem"):
        assert f.stat().st_mode & 0o777 == 0o600, f
    # The digest is the DER SHA-256 of the CA, as openssl computes it, and the chain verifies.
    der = subprocess.run(["openssl", "x509", "-in", str(d / "ca" / "ca.pem"), "-outform", "DER"],
                         capture_output=True, check=True).stdout
    import hashlib
    assert digest == hashlib.sha256(der).hexdigest()
    v = subprocess.run(["openssl", "verify", "-CAfile", str(d / "ca" / "ca.pem"), str(d / "b" / "cert.pem")],
                       capture_output=True, text=True)
    assert v.returncode == 0, v.stdout + v.stderr
    cert = x509.load_pem_x509_certificate((d / "b" / "cert.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value == "b"
    # The plan with that digest passes the checks on every host (ports: nothing listens on them here).
    plan = read_plan(_write_plan(tmp_path, ca_sha256=digest))
    from spawner.tls import preflight
    for h in ("sim", "a", "b"):
        assert preflight(plan, h, ports=False)["cert"] == d / h / "cert.pem"
    before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    r2 = _certs(tmp_path, plan_file)
    assert r2.returncode == 2 and r2.stderr.count("\n") == 1 and "never overwritten" in r2.stderr, r2.stderr
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before
    # A user's file in the target is refused too, and left alone.
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    assert _certs(tmp_path, plan_file, "mine").returncode == 2
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]      # no temp leftovers


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A plan with its certificates, and a foreign CA's certificates for host a."""
    from spawner.tls import make_certs
    tmp = tmp_path_factory.mktemp("tls")
    f = tmp / "plan.yaml"
    f.write_text(yaml.safe_dump(_doc(), sort_keys=False))
    digest = make_certs(read_plan(f), tmp / "certs")
    make_certs(read_plan(f), tmp / "foreign")
    f.write_text(yaml.safe_dump(_doc(ca_sha256=digest), sort_keys=False))
    return tmp, read_plan(f)


def _copy_host(src: Path, dst: Path):
    dst.mkdir(parents=True)
    for name in ("ca.pem", "cert.pem", "key.pem"):
        (dst / name).write_bytes((src / name).read_bytes())
    os.chmod(dst / "key.pem", 0o600)


def _variant(made, tmp_path, change):
    """The plan with host a's directory replaced by ``change(dir)``'s doing."""
    tmp, plan = made
    d = tmp_path / "certs"
    for h in ("sim", "a", "b"):
        _copy_host(tmp / "certs" / h, d / h)
    change(d / "a", tmp)
    f = tmp_path / "plan.yaml"
    f.write_text(yaml.safe_dump(_doc(ca_sha256=plan.ca_sha256), sort_keys=False))
    return read_plan(f)


def _expired(d, tmp):
    from cryptography.hazmat.primitives import serialization
    from cryptography import x509
    from spawner.tls import issue, write_host_files
    ca_key = serialization.load_pem_private_key((tmp / "certs" / "ca" / "ca.key").read_bytes(), None)
    ca = x509.load_pem_x509_certificate((tmp / "certs" / "ca" / "ca.pem").read_bytes())
    key, cert = issue(ca_key, ca, "a", "10.213.0.2", 1.0, not_before=datetime.datetime(2020, 1, 1,
                                                                                     tzinfo=datetime.timezone.utc))
    for name in ("ca.pem", "cert.pem", "key.pem"):
        (d / name).unlink()
    write_host_files(d, ca, key, cert)


def _rm(name):
    return lambda d, tmp: (d / name).unlink()


def _foreign_all(d, tmp):
    for name in ("ca.pem", "cert.pem", "key.pem"):
        (d / name).write_bytes((tmp / "foreign" / "a" / name).read_bytes())


def _foreign_cert(d, tmp):
    for name in ("cert.pem", "key.pem"):
        (d / name).write_bytes((tmp / "foreign" / "a" / name).read_bytes())


def _other_key(d, tmp):
    (d / "key.pem").write_bytes((tmp / "certs" / "b" / "key.pem").read_bytes())


@pytest.mark.parametrize("change, words", [
    (_expired, "cert.pem: expired on 2020-01-02"),
    (_foreign_all, "ca.pem: SHA-256 "),
    (_foreign_cert, "cert.pem: not signed by the plan's CA"),
    (_other_key, "key.pem: is not the key of"),
    (_rm("key.pem"), "key.pem: cannot read: No such file or directory"),
    (lambda d, tmp: (d / "cert.pem").write_text("hello"), "cert.pem: not a PEM certificate"),
    (lambda d, tmp: os.chmod(d / "key.pem", 0o644), "key.pem: mode 0644: a private key must not be readable"),
    (lambda d, tmp: (d / "cert.pem").write_bytes((tmp / "certs" / "ca" / "ca.pem").read_bytes()),
     "is a CA certificate"),
])
def test_preflight_refuses_a_bad_host_in_one_line_naming_it(made, tmp_path, change, words):
    from spawner.tls import TlsError, preflight
    plan = _variant(made, tmp_path, change)
    assert preflight(plan, "b", ports=False)          # the other hosts are fine
    with pytest.raises(TlsError) as e:
        preflight(plan, "a", ports=False)
    msg = str(e.value)
    assert msg.startswith("host a: ") and words in msg and "\n" not in msg, msg


def test_preflight_needs_ca_sha256_and_free_ports(made):
    from spawner.tls import TlsError, preflight
    tmp, plan = made
    import dataclasses
    with pytest.raises(PlanError, match="ca_sha256: missing"):
        preflight(dataclasses.replace(plan, ca_sha256=None), "a", ports=False)
    # A host on 127.0.0.1 whose second port is taken.
    h = dataclasses.replace(plan.host("a"), address="127.0.0.1", tls_port=0)
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen()
    port = s.getsockname()[1]
    try:
        h = dataclasses.replace(h, tls_port=port - 1)
        p2 = dataclasses.replace(plan, hosts=(plan.host("sim"), h, plan.host("b")))
        with pytest.raises(TlsError, match=rf"^host a: port 127.0.0.1:{port} \(of segment_02\) is not free"):
            preflight(p2, "a")
    finally:
        s.close()


def test_profiles_are_tls_tcp_only_and_the_env_adds_no_transport(made):
    from soft_arm.dds import tls_profile_xml
    from spawner.tls import UNENCRYPTED_ENV, openssl_conf_text, strip_env
    xml = tls_profile_xml(3, address="10.213.0.2", listen_port=27100, peers=[("10.213.0.1", 27100)],
                          cert="/c/cert.pem", key="/c/key.pem", ca="/c/ca.pem")
    import xml.etree.ElementTree as ET
    root = ET.fromstring(xml)
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    types = [t.text for t in root.iterfind(".//d:transport_descriptor/d:type", ns)]
    assert types == ["TCPv4"]
    assert root.find(".//d:useBuiltinTransports", ns).text == "false"
    assert root.find(".//d:listening_ports/d:port", ns).text == "27100"
    assert root.find(".//d:tls/d:verify_file", ns).text == "/c/ca.pem"
    assert "udpv4" not in xml.lower() and "SHM" not in xml and "handshake_role" not in xml
    assert [x.text for x in root.iterfind(".//d:initialPeersList//d:physical_port", ns)] == ["27100"]
    # Socket buffers asked for explicitly (Fast DDS would fix them at 64 KiB: soft_arm.dds.TLS_SOCKET_BUFFER_BYTES).
    from soft_arm.dds import TLS_SOCKET_BUFFER_BYTES
    for tag in ("sendBufferSize", "receiveBufferSize"):
        assert int(root.find(f".//d:transport_descriptor/d:{tag}", ns).text) == TLS_SOCKET_BUFFER_BYTES >= 1 << 22
    # The highest listener connects to no one: no (empty, refused) initialPeersList at all.
    last = tls_profile_xml(3, address="10.213.0.2", listen_port=27100, peers=[], cert="c", key="k", ca="a")
    assert "initialPeersList" not in last and "<builtin>" not in last
    ET.fromstring(last)
    client = tls_profile_xml(3, address="10.213.0.2", listen_port=None, peers=[("10.213.0.1", 27100)],
                             cert="c", key="k", ca="a")
    assert "listening_ports" not in client
    env = strip_env({"ROS_LOCALHOST_ONLY": "1", "ROS_STATIC_PEERS": "x", "ROS_DISCOVERY_SERVER": "y",
                     "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "HOME": "/root"})
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "HOME": "/root"}
    assert not set(UNENCRYPTED_ENV) & set(env)
    conf = openssl_conf_text()
    assert "VerifyMode = Peer,Require" in conf and "MinProtocol = TLSv1.2" in conf


def test_a_host_that_caps_socket_buffers_below_the_profiles_is_warned_in_one_line(tmp_path):
    from soft_arm.dds import TLS_SOCKET_BUFFER_BYTES
    from spawner.tls import socket_buffer_warning
    for key in ("wmem_max", "rmem_max"):
        (tmp_path / key).write_text(f"{TLS_SOCKET_BUFFER_BYTES}\n")
    assert socket_buffer_warning("a", tmp_path) is None
    (tmp_path / "wmem_max").write_text("212992\n")
    w = socket_buffer_warning("a", tmp_path)
    assert "\n" not in w and w.startswith("warning: host a: net.core.wmem_max = 212992 B")
    assert f"sysctl -w net.core.wmem_max={TLS_SOCKET_BUFFER_BYTES}" in w and "rmem_max" not in w
    (tmp_path / "rmem_max").write_text(f"{TLS_SOCKET_BUFFER_BYTES - 1}\n")
    assert "net.core.rmem_max" in socket_buffer_warning("a", tmp_path)
    assert socket_buffer_warning("a", tmp_path / "absent") is None      # no /proc/sys: nothing to say


def test_a_tls_process_is_told_from_its_profile_for_its_teardown_allowance(tmp_path):
    # soft_arm.runtime.teardown allows a TLS process Fast DDS's pause after a failed handshake.
    from soft_arm.dds import TLS_RETRY_PAUSE_S, profile_uses_tls, profile_xml, tls_profile_xml
    tls = tmp_path / "tls.xml"
    tls.write_text(tls_profile_xml(3, address="10.213.0.2", listen_port=27100, peers=[], cert="c", key="k", ca="a"))
    udp = tmp_path / "udp.xml"
    udp.write_text(profile_xml(3, 4))
    assert profile_uses_tls({"FASTRTPS_DEFAULT_PROFILES_FILE": str(tls)})
    assert not profile_uses_tls({"FASTRTPS_DEFAULT_PROFILES_FILE": str(udp)})
    assert not profile_uses_tls({"FASTRTPS_DEFAULT_PROFILES_FILE": str(tmp_path / "missing.xml")})
    assert not profile_uses_tls({})
    assert TLS_RETRY_PAUSE_S == 5.0            # Fast DDS 2.14.5, TCPChannelResourceSecure::connect


def _spawn(args, tmp_path):
    from graph_fixtures import node_env
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "spawn.py"), *args], capture_output=True, text=True,
                          cwd=ROOT, env=node_env(), timeout=120)


@pytest.mark.parametrize("change, words", [(_expired, "cert.pem: expired on"), (_foreign_all, "(a foreign CA)")])
def test_spawner_refuses_a_host_with_an_expired_or_foreign_certificate_before_its_start(made, tmp_path, change,
                                                                                       words):
    """Host a of the plan is this machine (127.0.0.1): the refusal comes before any DDS or file."""
    tmp, plan = made
    d = tmp_path / "certs"
    for h in ("sim", "a", "b"):
        _copy_host(tmp / "certs" / h, d / h)
    change(d / "a", tmp)
    doc = _doc(ca_sha256=plan.ca_sha256)
    doc["hosts"]["a"]["address"] = "127.0.0.1"
    f = tmp_path / "plan.yaml"
    f.write_text(yaml.safe_dump(doc, sort_keys=False))
    out = tmp_path / "run"
    r = _spawn(["--plan", str(f), "--host", "a", "--out", str(out), "--skip-check"], tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    line = r.stderr.strip()
    assert line.startswith("error: host a: ") and words in line and "\n" not in line, line
    assert not out.exists() and r.stdout == ""


def test_spawner_refuses_tls_with_shared_memory_in_one_line(tmp_path):
    doc = _doc(shared_memory=True)
    doc["hosts"]["a"]["address"] = "127.0.0.1"
    f = tmp_path / "plan.yaml"
    f.write_text(yaml.safe_dump(doc, sort_keys=False))
    r = _spawn(["--plan", str(f), "--host", "a", "--out", str(tmp_path / "run")], tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "shared_memory: true: refused with security: tls" in r.stderr


def test_every_process_of_a_tls_host_gets_its_own_profile_conf_and_a_clean_env(made, tmp_path, monkeypatch):
    """The Graph of host a (127.0.0.1 here), built but not started: what each child would get."""
    from graph_fixtures import gains_for
    from spawner.processes import Graph
    from spawner.settings import read_settings
    from synthesis.gains import read_gain_dir
    tmp, plan = made
    d = tmp_path / "certs"
    for h in ("sim", "a", "b"):
        _copy_host(tmp / "certs" / h, d / h)
    doc = _doc(ca_sha256=plan.ca_sha256)
    doc["hosts"]["a"]["address"] = "127.0.0.1"
    doc["hosts"]["a"]["tls_port"] = 27150
    f = tmp_path / "plan.yaml"
    f.write_text(yaml.safe_dump(doc, sort_keys=False))
    for v in ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER"):
        monkeypatch.setenv(v, "1")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = tmp_path / "run"
    settings, spec = read_settings(["--plan", str(f), "--host", "a", "--out", str(out)])
    gains = read_gain_dir(gains_for(10), n=10)
    g = Graph(settings, spec, gains, log=lambda *a, **k: None)
    assert [p.name for p in g.procs] == [f"segment_{i:02d}" for i in range(1, 6)]
    assert g.tls_ports == {f"segment_{i:02d}": 27149 + i for i in range(1, 6)}
    seen = set()
    from types import SimpleNamespace
    # The clock watch is started with g.env (not started here: this test runs no DDS process).
    for p in g.procs + [SimpleNamespace(name="clock_watch", env=g.env)]:
        prof = Path(p.env["FASTRTPS_DEFAULT_PROFILES_FILE"])
        assert prof.parent == out / "tls" and prof.name == f"{p.name}.xml" and prof not in seen
        seen.add(prof)
        text = prof.read_text()
        port = g.tls_ports.get(p.name, 27155)              # the clock watch: the host's last port
        assert f"<listening_ports><port>{port}</port></listening_ports>" in text, p.name
        # Its peers are those it opens the connection to (higher ports here: those of host a).
        from spawner.tls import peers_of
        assert text.count("<physical_port>") == len(peers_of(g.plan, "127.0.0.1", port)) == 27155 - port
        assert f"<address>127.0.0.1</address><physical_port>{port}</physical_port>" not in text
        assert Path(p.env["OPENSSL_CONF"]) == out / "tls" / f"{p.name}.cnf"
        assert not {"ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER"} & set(p.env)
        assert p.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    # The tools: client-only, in the export lines and spawn.json.
    assert g.tools_env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str((out / "tls" / "client.xml").resolve())
    assert "listening_ports" not in (out / "tls" / "client.xml").read_text()
    assert "export OPENSSL_CONF=" in g.export_lines() and "ROS_LOCALHOST_ONLY" not in g.export_lines()
    assert (out / "fastdds.xml").read_text() == (out / "tls" / "client.xml").read_text()
