"""The deployment plan: which host runs what, and how the run goes (ROS-free).

A plan is a YAML mapping (format frozen in docs/GRAPH.md, "Deployment plan")::

    n: 10
    hosts:
      sim: {address: 10.213.0.1, simulator: true, recorder: true}
      a:   {address: 10.213.0.2, segments: "1-5", foxglove: "10.213.0.2:8765"}
      b:   {address: 10.213.0.3, segments: "6-10"}
    mode: lockstep            # optional keys, with their defaults
    duration: 20.0
    domain_id: 0
    discovery: {mode: peers}  # or {mode: server, server_host: sim, port: 11811}
    shared_memory: false
    security: none            # or tls, with certs: DIR and ca_sha256: <64 hex> (spawner.tls)

:func:`read_plan` parses and validates the whole plan before anything starts; every error is a
:class:`common.errors.PlanError` with one line naming the file and the key. :func:`check_host`
adds what only this machine can tell (the host's address exists here). Imports numpy-free
standard library, ``yaml`` and ``arm.names`` only.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import ipaddress
import math
import re
import socket
from pathlib import Path

import yaml

from arm.names import parse_segment_list
from arm.node_params import MODES
from common.errors import PlanError, SoftArmError
from spawner.flags import parse_foxglove
from spawner.tls import host_ports
from soft_arm.domain import MAX_DOMAIN_ID

__all__ = ["Plan", "Host", "Discovery", "read_plan", "parse_plan", "check_host", "gain_digest", "profile_kw",
           "DEFAULT_SERVER_PORT", "DISCOVERY_MODES", "TOP_KEYS", "HOST_KEYS", "SECURITY_MODES", "DEFAULT_TLS_PORT"]

DEFAULT_SERVER_PORT = 11811
DISCOVERY_MODES = ("peers", "server")
SECURITY_MODES = ("none", "tls")
#: First TLS listening port of a host (below Linux's ephemeral range 32768-60999).
DEFAULT_TLS_PORT = 27100
TOP_KEYS = ("n", "hosts", "mode", "duration", "rate", "domain_id", "discovery", "shared_memory", "gains",
            "gain_digest", "start_timeout", "host_lost_timeout", "security", "certs", "ca_sha256")
HOST_KEYS = ("address", "simulator", "recorder", "segments", "foxglove", "tls_port")
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,31}$")
_DIGEST = re.compile(r"^sha256:[0-9a-f]{64}$")
#: A plan file larger than this is not a plan (and would only slow the reader down).
MAX_PLAN_BYTES = 1 << 20


@dataclasses.dataclass(frozen=True)
class Host:
    """One host of the plan: its name, address and what it runs (segments 1-based, sorted)."""

    name: str
    address: str
    simulator: bool = False
    recorder: bool = False
    segments: tuple = ()
    #: ``[HOST:]PORT`` of the Foxglove bridge this host starts (``spawn.py --foxglove``), None for none.
    foxglove: str | None = None
    #: First of the host's TLS listening ports (``security: tls``; ``spawner.tls.host_ports``).
    tls_port: int = DEFAULT_TLS_PORT


@dataclasses.dataclass(frozen=True)
class Discovery:
    """How the participants find each other: unicast ``peers`` or a discovery ``server``."""

    mode: str = "peers"
    server_host: str | None = None
    port: int = DEFAULT_SERVER_PORT


@dataclasses.dataclass(frozen=True)
class Plan:
    """A validated deployment plan (see the module docstring for the keys)."""

    path: str
    n: int
    hosts: tuple
    mode: str = "lockstep"
    duration: float = 20.0
    rate: float | None = None
    domain_id: int = 0
    discovery: Discovery = Discovery()
    shared_memory: bool = False
    gains: str | None = None
    gain_digest: str | None = None
    start_timeout: float = 120.0
    host_lost_timeout: float = 10.0
    #: ``none`` or ``tls`` (Fast DDS TLS over TCP between every pair of processes; ``spawner.tls``).
    security: str = "none"
    #: Certificate directory (``python -m spawner certs``), resolved against the plan file's directory.
    certs: str | None = None
    #: SHA-256 of the CA certificate's DER form, 64 lower-case hex digits.
    ca_sha256: str | None = None

    def host(self, name: str) -> Host:
        """The host called ``name`` (PlanError naming the hosts there are otherwise)."""
        for h in self.hosts:
            if h.name == name:
                return h
        raise PlanError(f"{self.path}: --host", f"{name!r} is not a host of the plan "
                        f"(hosts: {', '.join(h.name for h in self.hosts)})")

    @property
    def simulator_host(self) -> Host:
        return next(h for h in self.hosts if h.simulator)

    @property
    def recorder_host(self) -> Host:
        return next((h for h in self.hosts if h.recorder), self.simulator_host)

    @property
    def server_host(self) -> Host | None:
        return self.host(self.discovery.server_host) if self.discovery.mode == "server" else None

    @property
    def addresses(self) -> list:
        return [h.address for h in self.hosts]

    def processes_on(self, name: str, per_segment: bool = True) -> int:
        """How many DDS participants the spawner of host ``name`` starts (for the peer list)."""
        h = self.host(name)
        segs = len(h.segments) if per_segment else (1 if h.segments else 0)
        return segs + (1 if h.simulator else 0) + (1 if h.recorder else 0) + (1 if h.foxglove else 0)

    def records_on(self, name: str) -> bool:
        """True if host ``name`` runs the recorder (its ``recorder`` key, else the simulator host)."""
        h = self.host(name)
        return h.recorder or (h.simulator and not any(x.recorder for x in self.hosts))

    @property
    def certs_dir(self) -> Path | None:
        """``certs`` as a path (relative to the plan file's directory), None without it."""
        if self.certs is None:
            return None
        p = Path(self.certs)
        return p if p.is_absolute() else Path(self.path).parent / p


def _bool(where, v):
    if not isinstance(v, bool):
        raise PlanError(where, f"{v!r}: must be true or false")
    return v


def _number(where, v, lo, hi, *, integer=False, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise PlanError(where, f"{v!r}: must be a{'n integer' if integer else ' number'}")
    if isinstance(v, float) and not math.isfinite(v):
        raise PlanError(where, f"{v!r}: must be finite")
    if v < lo or v > hi or (lo_open and v == lo):
        raise PlanError(where, f"{v!r}: must be in {'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return v


def _address(where, v):
    if not isinstance(v, str):
        raise PlanError(where, f"{v!r}: must be an IPv4 address such as 10.213.0.2")
    try:
        a = ipaddress.IPv4Address(v)
    except ValueError:
        raise PlanError(where, f"{v[:60]!r}: must be an IPv4 address such as 10.213.0.2") from None
    if a.is_multicast or a.is_unspecified or a == ipaddress.IPv4Address("255.255.255.255"):
        raise PlanError(where, f"{v!r}: must be a unicast address of the host")
    return str(a)


def _foxglove(where, v, address):
    """A host's ``foxglove`` value: ``spawn.py --foxglove``'s ``[HOST:]PORT`` (an integer is a PORT).

    HOST, when given, must be one the host can bind: its plan ``address``, 127.0.0.1 or 0.0.0.0.
    """
    if isinstance(v, bool) or not isinstance(v, (str, int)):
        raise PlanError(where, f"{str(v)[:40]!r}: must be [HOST:]PORT, e.g. \"{address}:8765\" or 8765")
    text = str(v)
    try:
        host, _ = parse_foxglove(text)
    except SoftArmError as e:
        raise PlanError(where, f"{text[:60]!r}: {getattr(e, 'reason', e)}") from None
    if host not in (address, "127.0.0.1", "0.0.0.0"):
        raise PlanError(where, f"{text[:60]!r}: HOST must be the host's address {address}, 127.0.0.1 or 0.0.0.0")
    return text


def _key(k) -> str:
    """A key of the document as it may appear in a one-line message: cut, control characters escaped."""
    text = str(k)[:40]
    return text if text.isprintable() else repr(text)


def parse_plan(doc, path: str = "plan") -> Plan:
    """Validate a parsed plan (a mapping) and return the :class:`Plan`.

    The checks run in a fixed order (top-level keys, each host, the hosts together, the run keys,
    discovery, security, the TLS ports), so a plan with several faults always names the same one.

    Raises
    ------
    PlanError
        One line naming ``path``, the key and what is wrong.
    """
    n, hosts_doc = _top_level(doc, path)
    hosts = _hosts(hosts_doc, n, path)
    _check_roles(hosts, n, path)
    kw = _run_keys(doc, path)
    if "discovery" in doc:
        kw["discovery"] = _discovery(doc["discovery"], path, hosts, hosts_doc)
    _security(doc, path, kw)
    plan = Plan(path=path, n=n, hosts=tuple(hosts), **kw)
    _check_tls_ports(plan)
    return plan


def _top_level(doc, path):
    """``doc`` a mapping of known keys with ``n`` and ``hosts``: ``(n, hosts mapping)``."""
    if not isinstance(doc, dict):
        raise PlanError(path, "a plan is a mapping with keys n and hosts")
    for k in doc:
        if k not in TOP_KEYS:
            raise PlanError(f"{path}: {_key(k)}", f"unknown key (keys: {', '.join(TOP_KEYS)})")
    if "n" not in doc or "hosts" not in doc:
        raise PlanError(path, f"missing key {'n' if 'n' not in doc else 'hosts'}")
    n = _number(f"{path}: n", doc["n"], 3, 10000, integer=True)
    hosts_doc = doc["hosts"]
    if not isinstance(hosts_doc, dict) or not hosts_doc:
        raise PlanError(f"{path}: hosts", "must map host names to {address: ..., ...}")
    return n, hosts_doc


def _hosts(hosts_doc, n: int, path) -> list:
    """Every host of ``hosts``, in the plan's order: addresses distinct, each segment on one host at most."""
    hosts, owner, seen_addr = [], {}, {}
    for name, h in hosts_doc.items():
        hosts.append(_host(name, h, n, path, owner, seen_addr))
    return hosts


def _host(name, h, n: int, path, owner: dict, seen_addr: dict) -> Host:
    """One entry of ``hosts``; ``owner`` (segment -> host name) and ``seen_addr`` (address -> host
    name) hold the hosts before it and get this one added."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise PlanError(f"{path}: hosts", f"{str(name)[:40]!r}: a host name is a letter then up to 31 "
                        "letters, digits, '_' or '-'")
    w = f"{path}: hosts.{name}"
    if not isinstance(h, dict):
        raise PlanError(w, "must be a mapping {address: ..., simulator: ..., recorder: ..., segments: ...}")
    for k in h:
        if k not in HOST_KEYS:
            raise PlanError(f"{w}.{_key(k)}", f"unknown key (keys: {', '.join(HOST_KEYS)})")
    if "address" not in h:
        raise PlanError(w, "missing key address")
    addr = _address(f"{w}.address", h["address"])
    if addr in seen_addr:
        raise PlanError(f"{w}.address", f"{addr} is also the address of host {seen_addr[addr]}")
    seen_addr[addr] = name
    sim = _bool(f"{w}.simulator", h.get("simulator", False))
    rec = _bool(f"{w}.recorder", h.get("recorder", False))
    segs = _host_segments(w, h.get("segments"), n, name, owner)
    fox = _foxglove(f"{w}.foxglove", h["foxglove"], addr) if h.get("foxglove") is not None else None
    if not (sim or rec or segs):
        # The bridge alone would not end with the run (it does not follow the run state).
        raise PlanError(w, "runs nothing (give it segments, simulator: true or recorder: true)")
    tls_port = _number(f"{w}.tls_port", h.get("tls_port", DEFAULT_TLS_PORT), 1024, 65535, integer=True)
    return Host(name, addr, sim, rec, segs, fox, tls_port)


def _host_segments(w, v, n: int, name, owner: dict) -> tuple:
    """A host's ``segments`` (None: none) as a sorted tuple, each in 1..n and on no other host."""
    if v is None:
        return ()
    try:
        segs = tuple(parse_segment_list(v))
    except ValueError as e:
        raise PlanError(f"{w}.segments", str(e)) from None
    if segs[-1] > n:
        raise PlanError(f"{w}.segments", f"segment {segs[-1]} is beyond n = {n}")
    for s in segs:
        if s in owner:
            raise PlanError(f"{w}.segments", f"segment {s} is also on host {owner[s]}")
        owner[s] = name
    return segs


def _check_roles(hosts, n: int, path) -> None:
    """The hosts together: every segment on a host, one simulator, at most one recorder and one bridge."""
    owned = {s for h in hosts for s in h.segments}
    missing = [s for s in range(1, n + 1) if s not in owned]
    if missing:
        raise PlanError(f"{path}: hosts", f"segment {missing[0]} is on no host ({len(missing)} missing)")
    sims = [h.name for h in hosts if h.simulator]
    if len(sims) != 1:
        raise PlanError(f"{path}: hosts", f"exactly one host has simulator: true (found {len(sims)})")
    recs = [h.name for h in hosts if h.recorder]
    if len(recs) > 1:
        raise PlanError(f"{path}: hosts", f"at most one host has recorder: true (found {', '.join(recs)})")
    foxes = [h.name for h in hosts if h.foxglove]
    if len(foxes) > 1:
        raise PlanError(f"{path}: hosts", f"at most one host has foxglove (found {', '.join(foxes)})")


def _run_keys(doc, path) -> dict:
    """The optional keys of how the run goes (mode, duration, rate, ..., gain_digest) as Plan keywords."""
    kw = {}
    if "mode" in doc:
        if doc["mode"] not in MODES:
            raise PlanError(f"{path}: mode", f"{doc['mode']!r}: must be one of {', '.join(MODES)}")
        kw["mode"] = doc["mode"]
    if "duration" in doc:
        kw["duration"] = float(_number(f"{path}: duration", doc["duration"], 0, 1e7))
    if "rate" in doc:
        kw["rate"] = float(_number(f"{path}: rate", doc["rate"], 0, 1e5, lo_open=True))
    if "domain_id" in doc:
        kw["domain_id"] = _number(f"{path}: domain_id", doc["domain_id"], 0, MAX_DOMAIN_ID, integer=True)
    if "start_timeout" in doc:
        kw["start_timeout"] = float(_number(f"{path}: start_timeout", doc["start_timeout"], 0, 86400, lo_open=True))
    if "host_lost_timeout" in doc:
        kw["host_lost_timeout"] = float(_number(f"{path}: host_lost_timeout", doc["host_lost_timeout"], 0, 3600,
                                                lo_open=True))
    if "shared_memory" in doc:
        kw["shared_memory"] = _bool(f"{path}: shared_memory", doc["shared_memory"])
    if "gains" in doc:
        if not isinstance(doc["gains"], str) or not doc["gains"]:
            raise PlanError(f"{path}: gains", f"{doc['gains']!r}: must be a directory path")
        kw["gains"] = doc["gains"]
    if "gain_digest" in doc:
        if not isinstance(doc["gain_digest"], str) or not _DIGEST.match(doc["gain_digest"]):
            raise PlanError(f"{path}: gain_digest", f"{str(doc['gain_digest'])[:80]!r}: must be sha256:<64 hex "
                            "digits> (the sha256 of K.npz)")
        kw["gain_digest"] = doc["gain_digest"]
    return kw


def _discovery(d, path, hosts, hosts_doc) -> Discovery:
    """The ``discovery`` key; the server host defaults to the simulator's host."""
    if not isinstance(d, dict):
        raise PlanError(f"{path}: discovery", "must be a mapping {mode: peers | server, server_host, port}")
    for k in d:
        if k not in ("mode", "server_host", "port"):
            raise PlanError(f"{path}: discovery.{_key(k)}", "unknown key (keys: mode, server_host, port)")
    mode = d.get("mode", "peers")
    if mode not in DISCOVERY_MODES:
        raise PlanError(f"{path}: discovery.mode", f"{mode!r}: must be one of {', '.join(DISCOVERY_MODES)}")
    port = _number(f"{path}: discovery.port", d.get("port", DEFAULT_SERVER_PORT), 1024, 65535, integer=True)
    server = d.get("server_host")
    if mode == "server":
        if server is None:
            server = next(h.name for h in hosts if h.simulator)
        if not isinstance(server, str) or server not in hosts_doc:
            raise PlanError(f"{path}: discovery.server_host", f"{str(server)[:40]!r}: must be a host of the plan")
    elif server is not None:
        raise PlanError(f"{path}: discovery.server_host", "only with mode: server")
    return Discovery(mode, server, port)


def _check_tls_ports(plan: Plan) -> None:
    """With ``security: tls``: every host's listening ports (``spawner.tls.host_ports``) fit below 65536."""
    if plan.security != "tls":
        return
    for h in plan.hosts:
        ports = host_ports(plan, h.name)
        if max(ports.values()) > 65535:
            raise PlanError(f"{plan.path}: hosts.{h.name}.tls_port", f"{h.tls_port}: the host's {len(ports)} "
                            f"listening ports {h.tls_port}..{h.tls_port + len(ports) - 1} pass 65535")


def _security(doc, path, kw) -> None:
    """The keys ``security``, ``certs`` and ``ca_sha256`` into ``kw`` (``certs`` and ``ca_sha256`` are
    read with ``security: none`` too, and unused: switching TLS off is a one-line change)."""
    sec = doc.get("security", "none")
    if sec not in SECURITY_MODES:
        raise PlanError(f"{path}: security", f"{str(sec)[:40]!r}: must be one of {', '.join(SECURITY_MODES)}")
    kw["security"] = sec
    if "certs" in doc:
        if not isinstance(doc["certs"], str) or not doc["certs"]:
            raise PlanError(f"{path}: certs", f"{str(doc['certs'])[:60]!r}: must be a directory path "
                            "(python -m spawner certs --plan PLAN --out DIR makes it)")
        kw["certs"] = doc["certs"]
    if "ca_sha256" in doc:
        v = doc["ca_sha256"]
        if not isinstance(v, str) or not _SHA256.match(v):
            raise PlanError(f"{path}: ca_sha256", f"{str(v)[:80]!r}: must be 64 lower-case hex digits (the SHA-256 "
                            "of the CA certificate's DER form, printed by python -m spawner certs)")
        kw["ca_sha256"] = v
    if sec != "tls":
        return
    if "certs" not in kw:
        raise PlanError(f"{path}: certs", "missing: security: tls needs certs: DIR (python -m spawner certs "
                        "--plan PLAN --out DIR makes it)")
    if kw.get("shared_memory"):
        raise PlanError(f"{path}: shared_memory", "true: refused with security: tls (shared memory is not encrypted "
                        "and bypasses the TLS links)")
    if kw.get("discovery", Discovery()).mode == "server":
        raise PlanError(f"{path}: discovery.mode", "server: refused with security: tls (fast-discovery-server "
                        "speaks UDP only)")


def read_plan(path) -> Plan:
    """Read and validate a plan file (PlanError: one line naming the file and the key)."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_PLAN_BYTES:
            raise PlanError(p, f"larger than {MAX_PLAN_BYTES} bytes: not a plan")
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise PlanError(p, f"cannot read: {getattr(e, 'strerror', None) or e}") from None
    return parse_text(text, str(p))


def parse_text(text: str, path: str = "plan") -> Plan:
    """Parse YAML text as a plan (the fuzzed entry point of :func:`read_plan`)."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise PlanError(path, f"not YAML{where}") from None
    except (RecursionError, ValueError, TypeError, OverflowError):
        raise PlanError(path, "not YAML") from None
    return parse_plan(doc, path)


def address_is_local(address: str) -> bool:
    """True if ``address`` belongs to an interface of this machine (its network namespace)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((address, 0))
        return True
    except OSError as e:
        if e.errno == errno.EADDRNOTAVAIL:
            return False
        raise
    finally:
        s.close()


def check_host(plan: Plan, name: str) -> Host:
    """The host ``name`` of the plan, refused unless its address is on this machine."""
    h = plan.host(name)
    if not address_is_local(h.address):
        raise PlanError(f"{plan.path}: hosts.{name}.address", f"{h.address} is not an address of this machine "
                        "(run with the --host whose address this machine has)")
    return h


def profile_kw(plan: Plan | None, host: Host | None, server_tools: bool = False, lease_s: float | None = None) -> dict:
    """Keyword arguments of ``soft_arm.dds.profile_xml`` for ``host`` of ``plan`` (only the lease
    without a plan).

    ``server_tools``: the profile of a tool on the host in discovery-server mode (a super client).
    ``lease_s``: the participants' DDS lease, s (None: the profile's default).
    """
    lease = {"lease_s": float(lease_s)} if lease_s is not None else {}
    if plan is None:
        return lease
    kw = {"address": host.address, "peers": plan.addresses, "shared_memory": plan.shared_memory, **lease}
    if plan.discovery.mode == "server":
        kw.update(server=(plan.server_host.address, plan.discovery.port), super_client=server_tools)
        kw.pop("peers")
    return kw


def gain_digest(gains_dir) -> str:
    """``sha256:<hex>`` of a gain directory's ``K.npz`` (the source of truth of the gains)."""
    h = hashlib.sha256()
    with open(Path(gains_dir) / "K.npz", "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return "sha256:" + h.hexdigest()
