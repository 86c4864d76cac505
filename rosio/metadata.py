"""The rosbag2 bag description: ``metadata.yaml`` (version 8, Jazzy) and its twin in the MCAP file.

rosbag2 describes a bag twice: ``<dir>/metadata.yaml`` and, as its MCAP storage plugin does, a
``rosbag2`` metadata record inside the MCAP file holding the same YAML text. Both are built here
from one mapping (:func:`bag_info`), as are the ``offered_qos_profiles`` text of a topic
(:func:`qos_profiles_yaml`) and the name of the record that keeps ``custom_data`` in the MCAP file.
``metadata.yaml`` is written atomically (temp file + rename).
"""

from __future__ import annotations

from pathlib import Path

import yaml
from mcap.records import Metadata

from common.atomic import atomic_file

__all__ = ["METADATA_VERSION", "qos_profiles_yaml", "bag_info", "rosbag2_record", "write_metadata_yaml",
           "read_metadata_yaml", "CUSTOM_DATA_RECORD"]

METADATA_VERSION = 8  # rosbag2 in ROS 2 Jazzy
ROS_DISTRO = "jazzy"
# custom_data is also written into the MCAP file at open, so that reindex can restore it when a
# killed writer left no metadata.yaml
CUSTOM_DATA_RECORD = "rosbag2_custom_data"
# libyaml's emitter writes the same text about 5x faster; close() runs within a stop grace period
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _yaml(data) -> str:
    return yaml.dump(data, Dumper=_DUMPER, sort_keys=False, default_flow_style=False)


def qos_profiles_yaml(qos=None) -> str:
    """rosbag2 v8 ``offered_qos_profiles`` text for one rclpy QoSProfile (None: reliable, volatile, keep last 10).

    rosbag2 8 stores the list as a YAML string with the rmw enum values as integers.
    """
    if qos is None:
        history, depth, reliability, durability, liveliness = 1, 10, 1, 2, 1
        deadline = lifespan = lease = (0, 0)
        avoid = False
    else:
        history = int(qos.history)
        depth = int(qos.depth)
        reliability = int(qos.reliability)
        durability = int(qos.durability)
        liveliness = int(qos.liveliness)

        def split(d):
            ns = d.nanoseconds
            return divmod(ns, 1_000_000_000)

        deadline, lifespan, lease = (split(qos.deadline), split(qos.lifespan),
                                     split(qos.liveliness_lease_duration))
        avoid = bool(qos.avoid_ros_namespace_conventions)

    def t(sn):
        return {"sec": int(sn[0]), "nsec": int(sn[1])}

    profile = {"history": history, "depth": depth, "reliability": reliability,
               "durability": durability, "deadline": t(deadline), "lifespan": t(lifespan),
               "liveliness": liveliness, "liveliness_lease_duration": t(lease),
               "avoid_ros_namespace_conventions": avoid}
    return yaml.safe_dump([profile], default_flow_style=False, sort_keys=False).strip()


def bag_info(file_name: str, topics: list, t_min, t_max, custom_data: dict) -> dict:
    """The ``rosbag2_bagfile_information`` mapping; ``topics``: (name, type, qos, type hash, count)."""
    start = t_min or 0
    duration = (t_max - t_min) if t_min is not None else 0
    count = sum(t[4] for t in topics)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": type_name, "serialization_format": "cdr",
                                "offered_qos_profiles": qos, "type_description_hash": thash},
             "message_count": k}
            for name, type_name, qos, thash, k in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name,
                   "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration},
                   "message_count": count}],
        "custom_data": dict(custom_data) or None,
        "ros_distro": ROS_DISTRO,
    }


def rosbag2_record(info: dict) -> Metadata:
    """The MCAP ``rosbag2`` metadata record of the mapping :func:`bag_info` returns."""
    return Metadata(name="rosbag2", metadata={"serialized_metadata": _yaml(info), "ROS_DISTRO": ROS_DISTRO})


def write_metadata_yaml(bag_dir: Path, info: dict) -> None:
    """metadata.yaml, atomically: a reader sees the old file, none, or the whole new one."""
    text = _yaml({"rosbag2_bagfile_information": info}).encode("utf-8")
    # the mode of the bag's other file (0644), whatever the umask
    atomic_file(Path(bag_dir) / "metadata.yaml", lambda fh: fh.write(text), mode=0o644, fsync=True)


def read_metadata_yaml(bag_dir: Path) -> dict | None:
    """The ``rosbag2_bagfile_information`` mapping of ``bag_dir/metadata.yaml``; None if unreadable."""
    try:
        return yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return None
