"""rosio's bag writer against references: the bag the writer wrote before it moved, and rosbags' own writer.

``tests/data/bag_reference/ref`` was written by the writer as it was in ``ros2lite/bag.py`` (commit
2b06ad3, before the move to rosio) with :func:`write_reference_messages`; this test writes the same
messages with :mod:`rosio.writer` and with ``rosbags.rosbag2.Writer`` and reads all of them with rosbags.
To write the reference again (only for an intended format change)::

    .venv/bin/python tests/test_rosio_writer_reference.py --old-writer-from 2b06ad3 tests/data/bag_reference/ref
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "bag_reference" / "ref"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_QOS_BEST_EFFORT = """- history: 1
  depth: 5
  reliability: 2
  durability: 2
  deadline:
    sec: 0
    nsec: 0
  lifespan:
    sec: 0
    nsec: 0
  liveliness: 1
  liveliness_lease_duration:
    sec: 0
    nsec: 0
  avoid_ros_namespace_conventions: false"""
TOPICS = (("/clock", "rosgraph_msgs/msg/Clock"), ("/arm/segment_01/state", "sensor_msgs/msg/JointState"),
          ("/arm/segment_02/state", "sensor_msgs/msg/JointState"), ("/arm/run_state", "std_msgs/msg/String"),
          ("/arm/beam_marker", "visualization_msgs/msg/Marker"))


def reference_messages():
    """[(topic, log time ns, CDR bytes as a DDS reader may hand them over)] of four kinds of topic.

    Some payloads carry stray bytes after the message (as rclpy on Fast DDS returns them); the
    writer cuts them, so the bag holds ``cdr_size`` bytes.
    """
    M = TYPESTORE.types
    Time = M["builtin_interfaces/msg/Time"]
    Header = M["std_msgs/msg/Header"]
    out = []
    for k in range(240):
        t = 1_700_000_000_000_000_000 + k * 10_000_000
        stamp = Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
        out.append(("/clock", t, bytes(TYPESTORE.serialize_cdr(M["rosgraph_msgs/msg/Clock"](clock=stamp),
                                                               "rosgraph_msgs/msg/Clock"))))
        for seg in (1, 2):
            js = M["sensor_msgs/msg/JointState"](
                header=Header(stamp=stamp, frame_id=""), name=[f"segment_0{seg}"],
                position=np.array([0.001 * k * seg]),
                velocity=np.array([-0.5 * k]),
                effort=np.array([] if k % 3 else [2.5]))
            raw = bytes(TYPESTORE.serialize_cdr(js, "sensor_msgs/msg/JointState"))
            out.append((f"/arm/segment_0{seg}/state", t + seg, raw + b"\x00" * (k % 4)))
        if k % 10 == 0:
            text = "running" if k < 230 else "finished at step 230"
            out.append(("/arm/run_state", t + 5, bytes(TYPESTORE.serialize_cdr(
                M["std_msgs/msg/String"](data=text), "std_msgs/msg/String"))))
        if k % 40 == 0:
            out.append(("/arm/beam_marker", t + 7, bytes(TYPESTORE.serialize_cdr(_marker(k, stamp),
                                                                                 "visualization_msgs/msg/Marker"))))
    return out


def _marker(k, stamp):
    """A beam marker of 5 points (rosbags' message classes take every field)."""
    M = TYPESTORE.types
    P, Q, V = M["geometry_msgs/msg/Point"], M["geometry_msgs/msg/Quaternion"], M["geometry_msgs/msg/Vector3"]
    Header, Time = M["std_msgs/msg/Header"], M["builtin_interfaces/msg/Time"]
    no_bytes = np.zeros(0, dtype=np.uint8)
    return M["visualization_msgs/msg/Marker"](
        header=Header(stamp=stamp, frame_id="arm_base"), ns="beam", id=0, type=4, action=0,
        pose=M["geometry_msgs/msg/Pose"](position=P(x=0.0, y=0.0, z=0.0), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
        scale=V(x=0.01, y=0.0, z=0.0), color=M["std_msgs/msg/ColorRGBA"](r=1.0, g=1.0, b=1.0, a=1.0),
        lifetime=M["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
        points=[P(x=0.1 * i, y=0.0, z=-0.001 * k) for i in range(5)], colors=[], texture_resource="",
        texture=M["sensor_msgs/msg/CompressedImage"](header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),
                                                     format="", data=no_bytes),
        uv_coordinates=[], text="", mesh_resource="",
        mesh_file=M["visualization_msgs/msg/MeshFile"](filename="", data=no_bytes), mesh_use_embedded_materials=False)


def write_reference_messages(writer_class, qos_profiles_yaml, path):
    """Write :func:`reference_messages` with ``writer_class`` (small chunks: several of them), the
    topics' QoS text from ``qos_profiles_yaml``."""
    with writer_class(path, chunk_size=4096, custom_data={"model_hash": "sha256:0123", "run": "ref"}) as w:
        for topic, type_name in TOPICS:
            qos = _QOS_BEST_EFFORT if topic == "/arm/run_state" else qos_profiles_yaml()
            w.add_topic(topic, type_name, qos)
        for topic, t, raw in reference_messages():
            w.write(topic, raw, t)


def _read(bag):
    """(messages [(topic, type, log time, bytes)], connections {topic: (...)}, metadata.yaml mapping)."""
    with Reader(bag) as r:
        msgs = [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in r.messages()]
        conns = {c.topic: (c.msgtype, c.digest, c.msgcount, c.msgdef.data, c.ext.serialization_format,
                           c.ext.offered_qos_profiles) for c in r.connections}
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return msgs, conns, meta


def _records(mcap_file):
    from mcap.stream_reader import StreamReader
    with open(mcap_file, "rb") as f:
        return list(StreamReader(f, validate_crcs=True, skip_magic=False).records)


def test_the_moved_writer_writes_the_reference_bag_message_by_message(tmp_path):
    from rosio.metadata import qos_profiles_yaml
    from rosio.writer import BagWriter
    new = tmp_path / "ref"
    write_reference_messages(BagWriter, qos_profiles_yaml, new)
    ref_msgs, ref_conns, ref_meta = _read(REFERENCE)
    msgs, conns, meta = _read(new)
    assert len(ref_msgs) == len(reference_messages()) == 240 * 3 + 24 + 6
    assert msgs == ref_msgs                  # topic, type, log time and CDR bytes, in order
    assert conns == ref_conns and meta == ref_meta
    # the stray bytes after a message were cut, in the reference and now
    by_topic = [raw for tp, _, _, raw in msgs if tp == "/arm/segment_01/state"]
    assert len(set(map(len, by_topic))) == 2   # effort [] or [2.5]; never the padded lengths
    # every record is the same, chunks and summary included, but the header, which names the
    # writer: the offsets after it move by the difference of its length
    ref_rec, new_rec = _records(REFERENCE / "ref_0.mcap"), _records(new / "ref_0.mcap")
    assert ref_rec[0].library.startswith("ros2lite ") and new_rec[0].library.startswith("rosio ")
    shift = len(new_rec[0].library) - len(ref_rec[0].library)
    assert [_unshifted(r, shift) for r in new_rec[1:]] == [_unshifted(r, 0) for r in ref_rec[1:]]


def _unshifted(rec, shift):
    """A record with its file offsets moved back by ``shift`` bytes (the footer's CRC covers them)."""
    import dataclasses
    name = type(rec).__name__
    if name == "ChunkIndex":
        return dataclasses.replace(rec, chunk_start_offset=rec.chunk_start_offset - shift,
                                   message_index_offsets={k: v - shift for k, v in rec.message_index_offsets.items()})
    if name == "MetadataIndex":
        return dataclasses.replace(rec, offset=rec.offset - shift)
    if name == "SummaryOffset":
        return dataclasses.replace(rec, group_start=rec.group_start - shift)
    if name == "Footer":
        return dataclasses.replace(rec, summary_start=rec.summary_start - shift,
                                   summary_offset_start=rec.summary_offset_start - shift, summary_crc=None)
    return rec

def test_metadata_yaml_matches_what_rosbags_writes_for_the_same_messages(tmp_path):
    """rosbags' rosbag2 writer (v8, MCAP) and rosio.writer: the same metadata.yaml but for the fields
    that name the writer, and the same messages for rosbags' reader."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.rosbag2.metadata import parse_qos
    from rosio import interfaces
    from rosio.cdr import cdr_size
    from rosio.metadata import qos_profiles_yaml
    from rosio.writer import BagWriter
    ours = tmp_path / "ours"
    write_reference_messages(BagWriter, qos_profiles_yaml, ours)
    theirs = tmp_path / "theirs"
    w = Writer(theirs, version=8, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.set_custom_data("model_hash", "sha256:0123")
    w.set_custom_data("run", "ref")
    with w:
        conns = {}
        for topic, type_name in TOPICS:
            qos = _QOS_BEST_EFFORT if topic == "/arm/run_state" else qos_profiles_yaml()
            conns[topic] = w.add_connection(topic, type_name, msgdef=interfaces.complete_definition(type_name),
                                            rihs01=interfaces.type_hash(type_name),
                                            offered_qos_profiles=parse_qos(qos))
        for topic, t, raw in reference_messages():
            w.write(conns[topic], t, raw[:cdr_size(dict(TOPICS)[topic], raw)])
    m_ours, c_ours, meta_ours = _read(ours)
    m_theirs, c_theirs, meta_theirs = _read(theirs)
    assert m_ours == m_theirs and c_ours == c_theirs   # qos compared as rosbags parses it
    for meta in (meta_ours, meta_theirs):
        for t in meta["topics_with_message_count"]:      # the same profiles in two YAML layouts
            t["topic_metadata"]["offered_qos_profiles"] = parse_qos(t["topic_metadata"]["offered_qos_profiles"])
    assert meta_ours.pop("ros_distro") == "jazzy" and meta_theirs.pop("ros_distro") == "rosbags"
    assert meta_ours.pop("relative_file_paths") == ["ours_0.mcap"]
    assert meta_theirs.pop("relative_file_paths") == ["theirs.mcap"]
    assert meta_ours["files"][0].pop("path") == "ours_0.mcap" and meta_theirs["files"][0].pop("path") == "theirs.mcap"
    assert meta_ours == meta_theirs


def test_metadata_has_exactly_the_fields_of_rosbags_metadata_types(tmp_path):
    from rosbags.rosbag2.metadata import FileInformation, Metadata, TopicMetadata, TopicWithMessageCount
    from rosio.metadata import qos_profiles_yaml
    from rosio.writer import BagWriter
    write_reference_messages(BagWriter, qos_profiles_yaml, tmp_path / "b")
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())
    assert list(meta) == ["rosbag2_bagfile_information"]
    info = meta["rosbag2_bagfile_information"]
    assert set(info) == set(Metadata.__annotations__)
    for t in info["topics_with_message_count"]:
        assert set(t) == set(TopicWithMessageCount.__annotations__)
        assert set(t["topic_metadata"]) == set(TopicMetadata.__annotations__)
    assert [set(f) for f in info["files"]] == [set(FileInformation.__annotations__)]
    # the same text in the MCAP file's rosbag2 metadata record, as rosbag2's MCAP plugin stores it
    rec = [r for r in _records(tmp_path / "b" / "b_0.mcap") if type(r).__name__ == "Metadata" and r.name == "rosbag2"]
    assert len(rec) == 1 and yaml.safe_load(rec[0].metadata["serialized_metadata"]) == info


def test_rosio_needs_no_rclpy_for_bytes():
    """The recorder and the bridge get rclpy from elsewhere; rosio itself imports it only to
    serialise a message object."""
    code = ("import sys, tempfile, pathlib; from rosio import interfaces, writer\n"
            "d = pathlib.Path(tempfile.mkdtemp()) / 'b'\n"
            "with writer.BagWriter(d) as w:\n"
            "    w.add_topic('/s', 'std_msgs/msg/String')\n"
            "    w.write('/s', b'\\x00\\x01\\x00\\x00' + (3).to_bytes(4, 'little') + b'ab\\x00', 5)\n"
            "interfaces.complete_definition('sensor_msgs/msg/JointState')\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosio')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ("['rosio', 'rosio.cdr', 'rosio.interfaces', 'rosio.mcap_records', "
                                "'rosio.metadata', 'rosio.writer']")


def _write_with_old_writer(commit: str, out: Path) -> None:
    """Write the reference with ``ros2lite/bag.py`` and ``ros2lite/interfaces.py`` of ``commit``."""
    import importlib
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        pkg = Path(d) / "ros2lite"
        pkg.mkdir()
        (pkg / "__init__.py").write_text("")
        for name in ("bag.py", "interfaces.py"):
            text = subprocess.run(["git", "show", f"{commit}:ros2lite/{name}"], cwd=ROOT, check=True,
                                  capture_output=True, text=True).stdout
            (pkg / name).write_text(text)
        sys.path.insert(0, d)
        for m in [m for m in sys.modules if m == "ros2lite" or m.startswith("ros2lite.")]:
            del sys.modules[m]
        old = importlib.import_module("ros2lite.bag")
        assert old.__file__.startswith(d), old.__file__
        write_reference_messages(old.BagWriter, old.qos_profiles_yaml, out)


if __name__ == "__main__":
    import argparse
    p = argparse.ArgumentParser(description="write the reference bag with an earlier writer")
    p.add_argument("--old-writer-from", required=True, metavar="COMMIT")
    p.add_argument("out", type=Path)
    a = p.parse_args()
    _write_with_old_writer(a.old_writer_from, a.out)
    print(f"wrote {a.out}: {len(reference_messages())} messages")
