"""Fast DDS XML profile that keeps all traffic of a graph on loopback, and the client environment.

``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` alone let only 32 processes discover each other on
this machine (with 40 segment processes, 8 never matched). The profile written here instead
lists the participants' unicast discovery ports as initial peers, one per participant id:

    port = 7400 + 250 * domain + 10 + 2 * participant_id     (RTPS well-known ports, d0=0, d1=10)

with transports UDPv4 restricted to 127.0.0.1 plus shared memory, and Fast DDS's builtin
transports off, so nothing is sent on any other interface and no multicast is used at all.
Pure string work, no ROS import.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from common.atomic import atomic_file
from common.blas import one_thread_env

__all__ = ["DEFAULT_LEASE_S", "profile_xml", "write_profile", "client_env", "discovery_port", "MAX_PARTICIPANT_ID",
           "participants_for", "SERVER_PREFIX", "tls_profile_xml", "TLS_OPTIONS", "TLS_RETRY_PAUSE_S",
           "TLS_SOCKET_BUFFER_BYTES", "profile_uses_tls"]

#: Participant ids whose ports stay inside the domain's 250-port block: 10 + 2 * 119 + 1 < 250.
MAX_PARTICIPANT_ID = 119


#: Participant liveliness lease of the graph's profile, s (docs/GRAPH.md, "Real time").
DEFAULT_LEASE_S = 3.0


def _duration(tag: str, s: float) -> str:
    sec = int(s)
    return f"            <{tag}><sec>{sec}</sec><nanosec>{int(round((s - sec) * 1e9))}</nanosec></{tag}>"


def discovery_port(domain_id: int, participant_id: int) -> int:
    """Unicast metatraffic (discovery) port of a participant, RTPS default port mapping."""
    return 7400 + 250 * int(domain_id) + 10 + 2 * int(participant_id)


def participants_for(n_processes: int, spare: int = 16) -> int:
    """How many participant ids to list: the graph's processes plus spares for CLI tools and restarts."""
    return min(MAX_PARTICIPANT_ID + 1, int(n_processes) + int(spare))


#: GUID prefix of ``fast-discovery-server -i 0`` (the tool's id 0), for the clients' server list.
SERVER_PREFIX = "44.53.00.5f.45.50.52.4f.53.49.4d.41"


_WRITER_PROFILE = """    <data_writer profile_name="soft_arm_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
"""


def profile_xml(domain_id: int, n_participants: int, *, address: str = "127.0.0.1", peers=None,
                shared_memory: bool = True, server=None, super_client: bool = False,
                lease_s: float = DEFAULT_LEASE_S) -> str:
    """The XML text of the graph's profile (default participant profile).

    Parameters
    ----------
    domain_id : int
        ROS_DOMAIN_ID, 0..232.
    n_participants : int
        Participant ids 0..n_participants-1 of every peer address are listed as initial peers.
    address : str
        The one interface address the participants use (default loopback: the one-host graph;
        a host of a deployment plan gives its plan address).
    peers : list of str, optional
        Addresses whose discovery ports are listed (default ``[address]``).
    shared_memory : bool
        Add the shared-memory transport (one host only: between hosts it would hide the links).
    server : (str, int), optional
        Address and port of a ``fast-discovery-server``: the participants are its clients
        (``super_client``: super clients, which learn every endpoint: tools) instead of peers.
    lease_s : float
        Participant liveliness lease, s (announced every ``lease_s / 3``): a participant not heard
        from for that long is dropped with its endpoints, which is how a real-time node learns that
        a killed or cut-off peer is gone (Fast DDS's default, 20 s, is too long for that).
    """
    if not 0.1 <= float(lease_s) <= 3600:
        raise ValueError(f"lease_s={lease_s!r}: must be in [0.1, 3600] s")
    lease = _duration("leaseDuration", float(lease_s)) + "\n" + _duration("leaseAnnouncement", float(lease_s) / 3)
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"domain_id={domain_id!r}: must be in 0..232")
    n_participants = max(1, min(int(n_participants), MAX_PARTICIPANT_ID + 1))
    peers = [address] if peers is None else list(peers)
    shm_desc = ("      <transport_descriptor>\n        <transport_id>soft_arm_shm</transport_id>\n"
                "        <type>SHM</type>\n      </transport_descriptor>\n") if shared_memory else ""
    shm_use = "          <transport_id>soft_arm_shm</transport_id>\n" if shared_memory else ""
    discovery, what = _discovery_xml(domain_id, n_participants, peers, server, super_client, lease)
    shm_note = ' plus shared memory' if shared_memory else ''
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- soft_arm: UDPv4 on {address} only{shm_note} (domain {int(domain_id)}, {what}). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>soft_arm_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>{address}</address></interfaceWhiteList>
      </transport_descriptor>
{shm_desc}    </transport_descriptors>
    <!-- Reliable writers announce what they hold every 100 ms (Fast DDS default: 3 s), so a sample
         lost in transport (a socket or shared-memory buffer full while its reader was not
         scheduled) is asked for again within a fraction of a second, long before the writer's
         history (1000 samples of a step topic) drops it; with the default, fast runs lost samples
         for good (BENCHMARKS.md, "Measurements behind the code"). -->
{_WRITER_PROFILE}    <participant profile_name="soft_arm_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>soft_arm_udp_loopback</transport_id>
{shm_use}        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
{discovery}
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>{address}</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>{address}</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def _discovery_xml(domain_id, n_participants, peers, server, super_client, lease):
    """The ``<builtin>`` discovery part: initial peers, or a discovery server's client; and its one-line summary."""
    peer_lines = "\n".join(
        f"            <locator><udpv4><address>{a}</address><port>{discovery_port(domain_id, p)}"
        f"</port></udpv4></locator>" for a in peers for p in range(n_participants))
    if server is None:
        discovery = f"""          <discovery_config>
{lease}
          </discovery_config>
          <initialPeersList>
{peer_lines}
          </initialPeersList>"""
        what = f"{len(peers)} peer address(es) x {n_participants} participant ids"
    else:
        s_addr, s_port = server
        discovery = f"""          <discovery_config>
            <discoveryProtocol>{'SUPER_CLIENT' if super_client else 'CLIENT'}</discoveryProtocol>
            <discoveryServersList>
              <RemoteServer prefix="{SERVER_PREFIX}">
                <metatrafficUnicastLocatorList>
                  <locator><udpv4><address>{s_addr}</address><port>{int(s_port)}</port></udpv4></locator>
                </metatrafficUnicastLocatorList>
              </RemoteServer>
            </discoveryServersList>
{lease}
          </discovery_config>"""
        what = f"discovery server {s_addr}:{int(s_port)}"
    return discovery, what


#: OpenSSL options of every TLS context: TLS 1.2 or newer, no compression (CRIME).
TLS_OPTIONS = ("DEFAULT_WORKAROUNDS", "NO_COMPRESSION", "NO_SSLV2", "NO_SSLV3", "NO_TLSV1", "NO_TLSV1_1")

#: Fast DDS 2.14.5 sleeps this long in its TCP transport's one I/O thread after a failed TLS
#: handshake of a connection it opened (``TCPChannelResourceSecure::connect``: "Retry, but after a
#: big while"), and the transport's destructor joins that thread. A peer that is itself tearing
#: down when this process reconnects to it fails the handshake, so a TLS process's teardown may
#: take this much longer: ``soft_arm.runtime.teardown`` allows it.
TLS_RETRY_PAUSE_S = 5.0
#: SO_SNDBUF and SO_RCVBUF asked for on every TLS connection, bytes (the kernel doubles them and
#: caps them at net.core.wmem_max / rmem_max). Fast DDS 2.14.5 otherwise fixes both at its
#: maxMessageSize (64 KiB asked, 128 KiB given, no autotuning), and its TLS send is a blocking
#: write on the process's one TCP I/O thread, the thread every read of the process also waits
#: for: a write that waits for room stops all reading, the receive buffers fill, and a peer whose
#: receive buffer is full drops the segments that carry the acknowledgements its write waits for.
#: Measured: a simulator's send to one segment waited 187 s (no acknowledgement taken in, TCP
#: retransmission backoff 9, 114 KB unread on each of its links) after a start's discovery burst
#: of ~190 KB each way on one link; the arm never started (docs/GRAPH.md "Links between hosts: TLS").
TLS_SOCKET_BUFFER_BYTES = 4 * 1024 * 1024


def profile_uses_tls(env=None) -> bool:
    """True if the Fast DDS profile file named in ``env`` (default ``os.environ``) has a ``<tls>`` transport."""
    path = (os.environ if env is None else env).get("FASTRTPS_DEFAULT_PROFILES_FILE")
    if not path:
        return False
    try:
        return "<tls>" in Path(path).read_text(errors="replace")
    except OSError:
        return False


def _xml_text(v) -> str:
    from xml.sax.saxutils import escape   # pulls in urllib.request: only TLS profiles need it
    return escape(str(v))


def tls_profile_xml(domain_id: int, *, address: str, listen_port, peers, cert, key, ca) -> str:
    """The profile of one participant of a ``security: tls`` plan: Fast DDS TLS over TCPv4 only.

    Parameters
    ----------
    domain_id : int
        ROS_DOMAIN_ID (written in the comment; TCP locators carry the physical port).
    address : str
        The host's plan address: the interface the transport uses (same-host traffic goes to it too).
    listen_port : int or None
        The TCP port this participant accepts connections on; None: client-only (tools).
    peers : list of (str, int)
        ``(address, port)`` of every listening participant this one connects to.
    cert, key, ca : path-like
        The host's certificate chain, private key and CA certificate (PEM); ``cert`` None: the
        participant shows no certificate (a stranger of the tests: refused by every arm process).

    No UDP, no shared memory, builtin transports off; no fixed ``handshake_role`` (the side that
    opens a connection is decided by addresses and ports). TCP_NODELAY on: with Nagle's algorithm a
    step's small messages waited for the peer's delayed acknowledgement (lockstep step latency
    median 49 ms against 8 ms over UDP, BENCHMARKS.md "TLS links"). ``verify_mode`` VERIFY_PEER applies to
    the connecting side; the accepting side's demand for a certificate comes from the process's
    ``OPENSSL_CONF`` (``spawner.tls.openssl_conf_text``). Socket buffers of
    :data:`TLS_SOCKET_BUFFER_BYTES` each way (why: there).
    """
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"domain_id={domain_id!r}: must be in 0..232")
    listen = (f"        <listening_ports><port>{int(listen_port)}</port></listening_ports>\n"
              if listen_port is not None else "")
    peer_lines = "\n".join(
        f"            <locator><tcpv4><address>{a}</address><physical_port>{int(p)}</physical_port></tcpv4></locator>"
        for a, p in peers)
    own = "" if cert is None else (f"          <private_key_file>{_xml_text(key)}</private_key_file>\n"
                                   f"          <cert_chain_file>{_xml_text(cert)}</cert_chain_file>\n")
    # Fast DDS refuses an empty <initialPeersList> (and then falls back to its default UDP profile):
    # a participant that connects to no one (the highest port) has none.
    builtin = (f"        <builtin>\n          <initialPeersList>\n{peer_lines}\n          </initialPeersList>\n"
               f"        </builtin>\n") if peers else ""
    options = "".join(f"<option>{o}</option>" for o in TLS_OPTIONS)
    role = f"listening on {address}:{int(listen_port)}" if listen_port is not None else "client only"
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- soft_arm: TLS over TCPv4 only, {role} (domain {int(domain_id)}, {len(peers)} peers). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>soft_arm_tls</transport_id>
        <type>TCPv4</type>
        <interfaceWhiteList><address>{address}</address></interfaceWhiteList>
        <enable_tcp_nodelay>true</enable_tcp_nodelay>
        <sendBufferSize>{TLS_SOCKET_BUFFER_BYTES}</sendBufferSize>
        <receiveBufferSize>{TLS_SOCKET_BUFFER_BYTES}</receiveBufferSize>
{listen}        <tls>
{own}          <verify_file>{_xml_text(ca)}</verify_file>
          <verify_mode><verify>VERIFY_PEER</verify><verify>VERIFY_FAIL_IF_NO_PEER_CERT</verify></verify_mode>
          <options>{options}</options>
        </tls>
      </transport_descriptor>
    </transport_descriptors>
{_WRITER_PROFILE}    <participant profile_name="soft_arm_tls" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>soft_arm_tls</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
{builtin}      </rtps>
    </participant>
  </profiles>
</dds>
"""


def write_profile(path, domain_id: int, n_participants: int, **kw) -> Path:
    """Write the profile atomically (temp file + rename); returns the path (``kw``: :func:`profile_xml`)."""
    path = Path(path)
    text = profile_xml(domain_id, n_participants, **kw)
    return atomic_file(path, lambda f: f.write(text.encode()))


def client_env(profile_path, domain_id: int) -> dict:
    """Environment variables every process of the graph (and any client) needs."""
    return {
        "ROS_DOMAIN_ID": str(int(domain_id)),
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(Path(profile_path).resolve()),
        "FASTDDS_DEFAULT_PROFILES_FILE": str(Path(profile_path).resolve()),
        # Not LOCALHOST: with LOCALHOST, rmw_fastrtps adds its own transports on top of the profile
        # (measured: UDP sockets bound on 0.0.0.0 and on eth0). SUBNET leaves the profile alone,
        # and the profile allows 127.0.0.1 and shared memory only.
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
        **one_thread_env(),
    }


def _cli():  # pragma: no cover - convenience for users: python -m soft_arm.dds DOMAIN N > profile.xml
    d = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 60
    sys.stdout.write(profile_xml(d, n))


if __name__ == "__main__":  # pragma: no cover
    _cli()
