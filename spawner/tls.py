"""Mutually authenticated, encrypted links: Fast DDS TLS over TCP for a plan with ``security: tls``.

One job per function, the plan's TLS side (format frozen in docs/GRAPH.md, "Links between
hosts: TLS"):

* :func:`host_ports` - the listening port of every arm process of a host, by role;
* :func:`make_certs` - ``python -m spawner certs``: a CA and one certificate per plan host;
* :func:`preflight` - the checks before anything starts (key <-> certificate, chain to the plan's
  ``ca_sha256``, expiry, key file mode, free ports), :class:`TlsError` naming the host;
* :func:`apply` - every process of a :class:`spawner.processes.Graph` its own profile (its port, every
  other port as an initial peer), its own ``OPENSSL_CONF`` and an environment stripped of what adds
  unencrypted transports; the tools' client-only profile;
* :func:`start_listen_check` - after the start, each process listens on its port or the run fails.

Fast DDS itself is silent about all of this (a failed bind, unreadable TLS files, a broken
``OPENSSL_CONF`` only log, and a refused handshake logs nothing on either side), hence the checks.
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import os
import signal
import socket
import threading
import time
from pathlib import Path

from arm.names import segment_label
from common.atomic import atomic_dir, atomic_file
from common.errors import OutputExistsError, PlanError, SoftArmError
from soft_arm.dds import client_env, tls_profile_xml, TLS_SOCKET_BUFFER_BYTES

__all__ = ["TlsError", "host_ports", "all_listeners", "peers_of", "make_certs", "ca_sha256_of", "preflight",
           "socket_buffer_warning", "apply", "client_files", "strip_env", "openssl_conf_text", "start_listen_check",
           "listening_ports", "UNENCRYPTED_ENV", "CLOCK_WATCH", "BRIDGE"]

#: Environment variables that make rmw_fastrtps add UDP or shared-memory transports beside the
#: profile's TLS one (measured: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` did), or point a
#: participant at a UDP discovery server: removed from every child's environment.
UNENCRYPTED_ENV = ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER", "ROS_SUPER_CLIENT",
                   "FASTDDS_BUILTIN_TRANSPORTS", "FASTDDS_ENVIRONMENT_FILE")
CLOCK_WATCH = "clock_watch"
BRIDGE = "foxglove_bridge"
#: Days a host certificate of ``make_certs`` is valid (the CA: ten times that).
DEFAULT_DAYS = 365


class TlsError(SoftArmError, ValueError):
    """A TLS file or port of a host is unusable; the message names the host and the reason."""


def host_ports(plan, name: str) -> dict:
    """``{process name: port}`` of host ``name``: its ``tls_port`` P, P+1, ... by role.

    Order: the simulator, the recorder (where the plan puts it; reserved with ``--no-bag`` too),
    the segments ascending (one port each whatever the layout: ``--layout one-process`` listens on
    its first segment's), the Foxglove bridge (``foxglove`` key), the clock watch (every host: it
    follows ``--kill`` / ``--kick-at``, which any host may give). By role, not by start order, so
    every host knows every other host's ports from the plan alone.
    """
    h = plan.host(name)
    roles = (["beam_simulator"] if h.simulator else []) + (["recorder"] if plan.records_on(name) else []) + [
        segment_label(i, plan.n) for i in h.segments] + ([BRIDGE] if h.foxglove else []) + [CLOCK_WATCH]
    return {r: h.tls_port + k for k, r in enumerate(roles)}


def all_listeners(plan) -> list:
    """``(address, port)`` of every arm process of the plan (the initial peers of a client-only tool)."""
    return [(h.address, p) for h in plan.hosts for p in host_ports(plan, h.name).values()]


def _ip(address: str) -> tuple:
    return tuple(int(x) for x in address.split("."))


def peers_of(plan, address: str, port) -> list:
    """The initial peers of the participant listening on ``address:port`` (None: a client-only one).

    Exactly one side of each pair of listening participants opens the connection, the side Fast DDS
    2.14.5 itself picks once it has discovered the other (``TCPTransportInterface::OpenOutputChannel``):
    the lower listening port, or, for equal ports, the lower address. Measured (two namespace hosts,
    three listening and five client-only participants): with every listener listing every other,
    no pair of listeners ever discovered each other (each logged reset handshakes) while the
    clients saw them all; with this rule the listeners' samples arrived, the first after ~3.4 s.
    A client-only participant connects to every listener.
    """
    every = all_listeners(plan)
    if port is None:
        return every
    return [(a, q) for a, q in every if q > port or (q == port and _ip(a) > _ip(address))]


# --- certificates ------------------------------------------------------------------------------------------

def ca_sha256_of(pem: bytes) -> str:
    """SHA-256 (64 lower-case hex digits) of the DER form of a PEM certificate."""
    from cryptography import x509  # cryptography: loaded only to make or read certificates (a UDP run never needs it)
    from cryptography.hazmat.primitives.serialization import Encoding
    return hashlib.sha256(x509.load_pem_x509_certificate(pem).public_bytes(Encoding.DER)).hexdigest()


def _name(cn: str):
    from cryptography import x509  # cryptography: loaded only to make or read certificates (a UDP run never needs it)
    from cryptography.x509.oid import NameOID
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "soft_arm"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def issue(ca_key, ca_cert, cn: str, address: str | None, days: float, *, not_before=None):
    """A P-256 key and a certificate for ``cn`` signed by the CA (``address``: its IP SAN).

    Returns (key, certificate) as cryptography objects. ``not_before`` (UTC datetime) defaults to
    now minus 5 minutes (clocks of hosts differ a little).
    """
    from cryptography import x509  # cryptography: loaded only to make or read certificates (a UDP run never needs it)
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID
    key = ec.generate_private_key(ec.SECP256R1())
    t0 = not_before or datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(minutes=5)
    b = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(t0).not_valid_after(t0 + datetime.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False, content_commitment=False,
                                      data_encipherment=False, key_agreement=True, key_cert_sign=False,
                                      crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
         # Every arm process both accepts and opens connections: server and client.
         .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                        critical=False))
    if address is not None:
        b = b.add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.IPv4Address(address))]),
                            critical=False)
    return key, b.sign(ca_key, hashes.SHA256())


def new_ca(days: float, cn: str = "soft_arm CA"):
    """A self-signed P-256 CA: (key, certificate)."""
    from cryptography import x509  # cryptography: loaded only to make or read certificates (a UDP run never needs it)
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    key = ec.generate_private_key(ec.SECP256R1())
    t0 = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(minutes=5)
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(_name(cn))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(t0).not_valid_after(t0 + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False, content_commitment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    return key, cert


def key_pem(key) -> bytes:
    # cryptography: loaded only to make or read certificates (a UDP run never needs it)
    from cryptography.hazmat.primitives import serialization
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def cert_pem(cert) -> bytes:
    # cryptography: loaded only to make or read certificates (a UDP run never needs it)
    from cryptography.hazmat.primitives.serialization import Encoding
    return cert.public_bytes(Encoding.PEM)


def write_host_files(directory: Path, ca_cert, key, cert) -> None:
    """``ca.pem``, ``cert.pem`` and ``key.pem`` (mode 0600) into an existing ``directory``."""
    (directory / "ca.pem").write_bytes(cert_pem(ca_cert))
    (directory / "cert.pem").write_bytes(cert_pem(cert))
    fd = os.open(directory / "key.pem", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key_pem(key))


def make_certs(plan, out, days: float = DEFAULT_DAYS) -> str:
    """Make ``out/ca/{ca.pem,ca.key}`` and ``out/<host>/{ca.pem,cert.pem,key.pem}``; returns ca_sha256.

    Never overwrites: ``out`` must not exist or be empty (OutputExistsError otherwise). Written
    into a sibling temp directory, then renamed into place, so a failure leaves nothing. Keys are
    mode 0600, directories 0700. The CA key stays in ``out/ca``: copy only ``out/<host>`` to a host.
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OutputExistsError(f"{out}: exists and is not an empty directory; certificates are never "
                                "overwritten (give a new --out, or remove the old one yourself)")
    if not 0 < days <= 36500:
        raise SoftArmError(f"--days={days!r}: must be in (0, 36500]")
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out, mode=0o700) as tmp:        # an empty out (checked above) is replaced
        ca_key, ca_cert = new_ca(10 * days)
        (tmp / "ca").mkdir(mode=0o700)
        (tmp / "ca" / "ca.pem").write_bytes(cert_pem(ca_cert))
        fd = os.open(tmp / "ca" / "ca.key", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(key_pem(ca_key))
        for h in plan.hosts:
            d = tmp / h.name
            d.mkdir(mode=0o700)
            key, cert = issue(ca_key, ca_cert, h.name, h.address, days)
            write_host_files(d, ca_cert, key, cert)
    return ca_sha256_of(cert_pem(ca_cert))


# --- checks before the start -------------------------------------------------------------------------------

def host_files(plan, name: str) -> dict:
    """``{"ca": path, "cert": path, "key": path}`` of host ``name`` in the plan's certificate directory."""
    d = plan.certs_dir / name
    return {"ca": d / "ca.pem", "cert": d / "cert.pem", "key": d / "key.pem"}


def socket_buffer_warning(name: str, proc_sys: Path = Path("/proc/sys/net/core")) -> str | None:
    """One warning line when this host caps TLS socket buffers below what the profiles ask, else None.

    The kernel gives at most ``wmem_max`` / ``rmem_max`` (doubled) for SO_SNDBUF / SO_RCVBUF, so a
    host at the common default (212992 B) gives the TLS links a tenth of
    ``soft_arm.dds.TLS_SOCKET_BUFFER_BYTES``, and a start's discovery burst is more likely to stall a
    process's TCP I/O thread (docs/GRAPH.md "Links between hosts: TLS").
    """
    low = {}
    for key in ("wmem_max", "rmem_max"):
        try:
            v = int((proc_sys / key).read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        if v < TLS_SOCKET_BUFFER_BYTES:
            low[f"net.core.{key}"] = v
    if not low:
        return None
    fix = " ".join(f"{k}={TLS_SOCKET_BUFFER_BYTES}" for k in low)
    have = ", ".join(f"{k} = {v}" for k, v in low.items())
    return (f"warning: host {name}: {have} B, below the {TLS_SOCKET_BUFFER_BYTES} B the TLS links ask "
            f"for: smaller socket buffers, a start more likely to stall (sysctl -w {fix})")


def preflight(plan, name: str, *, now=None, ports: bool = True) -> dict:
    """Refuse a host whose TLS files or ports would fail silently; returns :func:`host_files`.

    Checks, each a :class:`TlsError` ``host NAME: FILE: reason`` (one line): ``ca_sha256`` given;
    the three files readable PEM; the key not readable by group or others; ``ca.pem``'s DER
    SHA-256 equals the plan's ``ca_sha256``; ``cert.pem`` signed by that CA, not a CA itself,
    valid now (not before its start, not after its end); the key is the certificate's; and (with
    ``ports``) every listening port of :func:`host_ports` free on the host's address.
    """
    where = f"host {name}"
    if plan.ca_sha256 is None:
        raise PlanError(f"{plan.path}: ca_sha256", "missing: security: tls needs the CA's ca_sha256 (printed by "
                        "python -m spawner certs)")
    files = host_files(plan, name)
    raw, ca, cert, key = _read_pems(where, files)
    _check_chain(where, files, plan, raw["ca"], ca, cert, key, now)
    if ports:
        _check_ports(where, plan, name)
    return files


def _read_pems(where, files):
    """Parse the host's CA, certificate and key (the key readable by its owner only).

    Returns ``(raw PEM bytes by file name, ca, cert, key)``.
    """
    from cryptography import x509  # cryptography: loaded only to make or read certificates (a UDP run never needs it)
    from cryptography.hazmat.primitives import serialization
    raw = {}
    for k, p in files.items():
        try:
            raw[k] = p.read_bytes()
        except OSError as e:
            raise TlsError(f"{where}: {p}: cannot read: {e.strerror}") from None
    mode = files["key"].stat().st_mode & 0o777
    if mode & 0o077:
        raise TlsError(f"{where}: {files['key']}: mode {mode:04o}: a private key must not be readable by group "
                       "or others (chmod 600)")
    try:
        ca = x509.load_pem_x509_certificate(raw["ca"])
    except ValueError:
        raise TlsError(f"{where}: {files['ca']}: not a PEM certificate") from None
    try:
        cert = x509.load_pem_x509_certificate(raw["cert"])
    except ValueError:
        raise TlsError(f"{where}: {files['cert']}: not a PEM certificate") from None
    try:
        key = serialization.load_pem_private_key(raw["key"], password=None)
    except (ValueError, TypeError) as e:
        raise TlsError(f"{where}: {files['key']}: not an unencrypted PEM private key ({str(e)[:60]})") from None
    return raw, ca, cert, key


def _check_chain(where, files, plan, ca_pem, ca, cert, key, now):
    """The CA is the plan's, the certificate a host's, signed by it and valid ``now``, the key its key."""
    from cryptography import x509  # cryptography: loaded only to make or read certificates (a UDP run never needs it)
    from cryptography.hazmat.primitives import serialization
    got = ca_sha256_of(ca_pem)
    if got != plan.ca_sha256:
        raise TlsError(f"{where}: {files['ca']}: SHA-256 {got[:16]}... is not the plan's ca_sha256 "
                       f"{plan.ca_sha256[:16]}... (a foreign CA)")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, Exception) as e:          # InvalidSignature has no common base
        raise TlsError(f"{where}: {files['cert']}: not signed by the plan's CA ({type(e).__name__}: "
                       f"{str(e)[:60] or 'bad signature'})") from None
    try:
        bc = cert.extensions.get_extension_for_class(x509.BasicConstraints).value
        if bc.ca:
            raise TlsError(f"{where}: {files['cert']}: is a CA certificate, not a host's")
    except x509.ExtensionNotFound:
        pass
    now = now or datetime.datetime.now(datetime.timezone.utc)
    if now < cert.not_valid_before_utc:
        raise TlsError(f"{where}: {files['cert']}: not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC "
                       "(check the host's clock)")
    if now > cert.not_valid_after_utc:
        raise TlsError(f"{where}: {files['cert']}: expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    if now > ca.not_valid_after_utc:
        raise TlsError(f"{where}: {files['ca']}: the CA expired on {ca.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    pub = serialization.PublicFormat.SubjectPublicKeyInfo
    if (key.public_key().public_bytes(serialization.Encoding.DER, pub)
            != cert.public_key().public_bytes(serialization.Encoding.DER, pub)):
        raise TlsError(f"{where}: {files['key']}: is not the key of {files['cert']}")


def _check_ports(where, plan, name):
    """Every listening port of the host free on its address (as its TLS transport will bind them)."""
    addr = plan.host(name).address
    for proc, port in host_ports(plan, name).items():
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        # As asio's acceptor does: a port in TIME_WAIT from an earlier run is free.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((addr, port))
        except OSError as e:
            raise TlsError(f"{where}: port {addr}:{port} (of {proc}) is not free: {e.strerror}") from None
        finally:
            s.close()


# --- profiles and environments -----------------------------------------------------------------------------

def openssl_conf_text() -> str:
    """An OpenSSL configuration under which every TLS context of the process demands a peer certificate.

    Fast DDS 2.14 applies its ``verify_mode`` to the listening side only after the handshake (and
    only the first ``<verify>``): without this, a client with a certificate of another CA, or none,
    was accepted. ``system_default`` applies to every ``SSL_CTX`` the process makes.
    """
    return ("# soft_arm: every TLS context of this process demands a certificate from its peer\n"
            "# (Fast DDS's own verify_mode does not reach the accepting side).\n"
            "openssl_conf = openssl_init\n\n[openssl_init]\nssl_conf = ssl_module\n\n"
            "[ssl_module]\nsystem_default = fastdds_tls\n\n"
            "[fastdds_tls]\nVerifyMode = Peer,Require\nMinProtocol = TLSv1.2\n")


def strip_env(env: dict) -> dict:
    """``env`` without :data:`UNENCRYPTED_ENV`, with a discovery range that adds no transport."""
    out = {k: v for k, v in env.items() if k not in UNENCRYPTED_ENV}
    out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    return out


def _write(path: Path, text: str) -> Path:
    return atomic_file(path, lambda f: f.write(text.encode()))


def client_files(plan, name: str, directory: Path, domain_id: int, label: str = "client") -> dict:
    """A client-only TLS profile and its OpenSSL config in ``directory``; returns the env they need.

    Client-only: no listening port; it connects to every arm process of the plan. For ``ros2``
    and other tools on the host (the export lines, ``spawn.json``), and the graph probe.
    """
    files = host_files(plan, name)
    h = plan.host(name)
    xml = _write(directory / f"{label}.xml", tls_profile_xml(
        domain_id, address=h.address, listen_port=None, peers=all_listeners(plan),
        cert=files["cert"].resolve(), key=files["key"].resolve(), ca=files["ca"].resolve()))
    conf = _write(directory / f"{label}.cnf", openssl_conf_text())
    env = client_env(xml, domain_id)
    env["OPENSSL_CONF"] = str(conf.resolve())
    return env


def apply(graph) -> None:
    """Give every process of ``graph`` (a TLS plan's host) its listening profile and OPENSSL_CONF.

    Writes ``OUT/tls/<process>.xml`` and ``.cnf`` per process, ``OUT/tls/client.*`` for the tools
    (``graph.client_env`` / ``tools_env``, so the export lines and ``spawn.json`` carry it), and
    ``OUT/fastdds.xml`` as the client profile too (no UDP profile is left in a TLS run directory).
    """
    plan, host, out = graph.plan, graph.host, graph.out
    d = out / "tls"
    d.mkdir(exist_ok=True)
    files = {k: p.resolve() for k, p in host_files(plan, host.name).items()}
    ports = host_ports(plan, host.name)
    domain = graph.settings.domain_id
    tools = client_files(plan, host.name, d, domain)
    _write(out / "fastdds.xml", Path(tools["FASTRTPS_DEFAULT_PROFILES_FILE"]).read_text())
    graph.client_env = dict(tools)
    graph.tools_env = dict(tools)
    graph.env = strip_env(dict(graph.env, **tools))
    graph.tls_ports = {}
    for p in graph.procs:
        # One process of several segments listens on its first segment's port.
        port = ports.get(p.name) or ports[_first_segment_label(graph)]
        xml = _write(d / f"{p.name}.xml", tls_profile_xml(
            domain, address=host.address, listen_port=port, peers=peers_of(plan, host.address, port),
            cert=files["cert"], key=files["key"], ca=files["ca"]))
        conf = _write(d / f"{p.name}.cnf", openssl_conf_text())
        env = strip_env(dict(p.env, **client_env(xml, domain)))
        env["OPENSSL_CONF"] = str(conf.resolve())
        p.env = env
        graph.tls_ports[p.name] = port
    cw = ports[CLOCK_WATCH]
    xml = _write(d / f"{CLOCK_WATCH}.xml", tls_profile_xml(
        domain, address=host.address, listen_port=cw, peers=peers_of(plan, host.address, cw),
        cert=files["cert"], key=files["key"], ca=files["ca"]))
    conf = _write(d / f"{CLOCK_WATCH}.cnf", openssl_conf_text())
    graph.env = dict(graph.env, **client_env(xml, domain), OPENSSL_CONF=str(conf.resolve()))


def _first_segment_label(graph) -> str:
    return segment_label(graph.my_segments[0], graph.n)


# --- after the start ---------------------------------------------------------------------------------------

def listening_ports() -> set:
    """TCP ports in LISTEN state in this network namespace (``/proc/net/tcp``)."""
    out = set()
    try:
        lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        return out
    for line in lines:
        parts = line.split()
        if len(parts) > 3 and parts[3] == "0A":       # TCP_LISTEN
            out.add(int(parts[1].rsplit(":", 1)[1], 16))
    return out


def start_listen_check(graph, failed: list, say, timeout: float = 60.0):
    """Check in the background that every running process of ``graph`` listens on its TLS port.

    A process alive ``timeout`` s after the start without its port (a failed bind, TLS files
    Fast DDS could not load, a profile it refused and replaced by its default UDP one) is a
    failure: one line appended to ``failed`` and printed, and the process is killed (it is off
    the TLS links). Returns the thread (None without TLS).
    """
    ports = getattr(graph, "tls_ports", None)
    if not ports:
        return None

    def run():
        t_end = time.monotonic() + timeout
        waiting = dict(ports)
        while waiting and time.monotonic() < t_end:
            time.sleep(0.5)
            up = listening_ports()
            for p in graph.procs:
                if p.name in waiting and (waiting[p.name] in up or p.poll() is not None or p.popen is None):
                    waiting.pop(p.name)
        for name, port in waiting.items():
            # Off the TLS links (a profile Fast DDS refused falls back to its default UDP one): stopped.
            line = (f"host {graph.host.name}: {name} does not listen on {graph.host.address}:{port} after "
                    f"{timeout:g} s: stopped")
            failed.append(line)
            say(f"error: {line}")
            for p in graph.procs:
                if p.name == name and p.popen is not None and p.poll() is None:
                    try:
                        os.killpg(p.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass

    t = threading.Thread(target=run, name="tls-listen-check", daemon=True)
    t.start()
    return t
