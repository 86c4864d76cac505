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

from pathlib import Path

__all__ = ["profile_xml", "write_profile", "client_env", "discovery_port", "MAX_PARTICIPANT_ID",
           "participants_for"]

#: Participant ids whose ports stay inside the domain's 250-port block: 10 + 2 * 119 + 1 < 250.
MAX_PARTICIPANT_ID = 119


def discovery_port(domain_id: int, participant_id: int) -> int:
    """Unicast metatraffic (discovery) port of a participant, RTPS default port mapping."""
    return 7400 + 250 * int(domain_id) + 10 + 2 * int(participant_id)


def participants_for(n_processes: int, spare: int = 16) -> int:
    """How many participant ids to list: the graph's processes plus spares for CLI tools and restarts."""
    return min(MAX_PARTICIPANT_ID + 1, int(n_processes) + int(spare))


def profile_xml(domain_id: int, n_participants: int) -> str:
    """The XML text of the loopback profile (default participant profile).

    Parameters
    ----------
    domain_id : int
        ROS_DOMAIN_ID, 0..232.
    n_participants : int
        Participant ids 0..n_participants-1 are listed as initial peers.
    """
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"domain_id={domain_id!r}: must be in 0..232")
    n_participants = max(1, min(int(n_participants), MAX_PARTICIPANT_ID + 1))
    peers = "\n".join(
        f"            <locator><udpv4><address>127.0.0.1</address><port>{discovery_port(domain_id, p)}"
        f"</port></udpv4></locator>" for p in range(n_participants))
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- Loopback-only discovery and transport for soft_arm (domain {int(domain_id)}, {n_participants} participant ids). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>soft_arm_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>soft_arm_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="soft_arm_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>soft_arm_udp_loopback</transport_id>
          <transport_id>soft_arm_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
{peers}
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def write_profile(path, domain_id: int, n_participants: int) -> Path:
    """Write the profile atomically (temp file + rename); returns the path."""
    path = Path(path)
    text = profile_xml(domain_id, n_participants)
    from sim.atomic import atomic_file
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
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }


def _cli():  # pragma: no cover - convenience for users: python -m soft_arm.dds DOMAIN N > profile.xml
    import sys
    d = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 60
    sys.stdout.write(profile_xml(d, n))


if __name__ == "__main__":  # pragma: no cover
    _cli()
