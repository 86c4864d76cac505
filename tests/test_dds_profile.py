"""soft_arm.dds: the Fast DDS profile of the graph (pure string work, no ROS)."""

import pytest


def test_the_dds_profile_carries_the_participant_lease_in_both_discovery_modes():
    """The lease is what tells a real-time node that a killed or cut-off peer is gone
    (docs/GRAPH.md, "Real time"): written in peer and in server mode, validated."""
    import xml.etree.ElementTree as ET
    from soft_arm.dds import DEFAULT_LEASE_S, profile_xml
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    for kw in ({}, {"server": ("10.0.0.1", 11811)}):
        root = ET.fromstring(profile_xml(3, 20, lease_s=1.5, **kw))
        dc = root.findall(".//d:participant/d:rtps/d:builtin/d:discovery_config", ns)
        assert len(dc) == 1, kw
        lease, ann = dc[0].find("d:leaseDuration", ns), dc[0].find("d:leaseAnnouncement", ns)
        assert (lease.find("d:sec", ns).text, lease.find("d:nanosec", ns).text) == ("1", "500000000")
        assert (ann.find("d:sec", ns).text, ann.find("d:nanosec", ns).text) == ("0", "500000000")
    assert "<leaseDuration><sec>3</sec>" in profile_xml(0, 5) and DEFAULT_LEASE_S == 3.0
    with pytest.raises(ValueError, match="lease_s"):
        profile_xml(0, 5, lease_s=0.0)
