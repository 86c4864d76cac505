"""CPU time per message of the bag writer (rosio.writer), against the libraries' writers or another version.

Writes 50 000 JointState messages (CDR bytes as a raw subscription delivers them, 60 bytes,
spread over 40 topics as the simulator's N = 40 bag) into a zstd bag with 1 MB chunks and closes
it; reports process CPU time per message (wall time on a shared machine measures the load), the
best and the median of ``--reps`` repetitions, writers interleaved, and what that is in steps/s of
an N = 40 bag (121.1 messages per step) if writing the bag were all a step did. Writers:

* ``rosio``: :class:`rosio.writer.BagWriter`;
* ``mcap``: the same records through ``mcap.writer.Writer`` (schemas, channels with rosbag2's
  channel metadata, the ``rosbag2`` and custom-data metadata records; metadata.yaml from rosio.metadata);
* ``rosbags``: ``rosbags.rosbag2.Writer`` (version 8, MCAP storage, zstd), metadata.yaml its own;
* ``other``: ``--compare-with OLD_BAG_PY`` timed the same way.

Before timing, one bag of each writer is read back with rosbags and compared message by message
(topic, log time, CDR bytes). Usage::

    python scripts/bench/bag_writer.py [--writers rosio,mcap,rosbags] [--compare-with OLD_BAG_PY] [--reps 6]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
MSGS_PER_STEP_N40 = 121.1   # N sensors + N states + N commands + /clock + a marker every 10 steps


def _js_cdr(k: int) -> bytes:
    """sensor_msgs/JointState as CDR: name ["segment_01"], position [k] (see tests/test_rosio_writer.py)."""
    return (b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 1) + b"\x00\x00\x00\x00"
            + struct.pack("<II", 1, 11) + b"segment_01\x00\x00" + struct.pack("<I", 1)
            + struct.pack("<d", float(k)) + struct.pack("<II", 0, 0))


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod   # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


class _Closing:
    """``with`` support for the library writers: closed on leaving the block."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class McapLibraryWriter(_Closing):
    """rosio.writer's bag, its records written by ``mcap.writer.Writer`` (benchmark and comparison only).

    Not interruption-safe (see docs/GRAPH.md, "The bag under interruption").
    """

    def __init__(self, path, *, compression: str = "zstd", chunk_size: int = 1024 * 1024, custom_data=None):
        from mcap.writer import CompressionType, Writer
        from rosio import metadata
        from rosio.cdr import cdr_size
        self._cdr_size = cdr_size
        self.path = Path(path)
        self.path.mkdir(parents=True)
        self.file_name = f"{self.path.name}_0.mcap"
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._file = open(self.path / self.file_name, "wb")
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._w = Writer(self._file, chunk_size=chunk_size, compression=kind)
        self._w.start(profile="ros2", library="rosio-bench mcap-python")
        if self.custom_data:
            self._w.add_metadata(metadata.CUSTOM_DATA_RECORD, self.custom_data)
        self._schemas: dict = {}
        self._topics: dict = {}   # name -> [channel id, type, qos, hash, count, t_min, t_max]
        self.closed = False

    def add_topic(self, name, type_name, qos_profiles_yaml=""):
        from rosio import interfaces
        full = interfaces.normalize(type_name)
        if name in self._topics:
            return
        sid = self._schemas.get(full)
        if sid is None:
            sid = self._schemas[full] = self._w.register_schema(full, "ros2msg",
                                                                interfaces.complete_definition(full).encode())
        thash = interfaces.type_hash(full)
        cid = self._w.register_channel(name, "cdr", sid, {"offered_qos_profiles": qos_profiles_yaml,
                                                          "topic_type_hash": thash})
        self._topics[name] = [cid, full, qos_profiles_yaml, thash, 0, None, None]

    def write(self, topic, data, t_ns=None):
        tp = self._topics[topic]
        end = self._cdr_size(tp[1], data)
        t = time.time_ns() if t_ns is None else int(t_ns)
        self._w.add_message(tp[0], t, bytes(data[:end]), t, tp[4] & 0xFFFFFFFF)
        tp[4] += 1
        tp[5] = t if tp[5] is None else min(tp[5], t)
        tp[6] = t if tp[6] is None else max(tp[6], t)

    @property
    def message_count(self):
        return sum(tp[4] for tp in self._topics.values())

    def close(self):
        if self.closed:
            return
        from rosio import metadata
        lo = [tp[5] for tp in self._topics.values() if tp[5] is not None]
        hi = [tp[6] for tp in self._topics.values() if tp[6] is not None]
        info = metadata.bag_info(self.file_name, [(n, tp[1], tp[2], tp[3], tp[4]) for n, tp in self._topics.items()],
                             min(lo) if lo else None, max(hi) if hi else None, self.custom_data)
        record = metadata.rosbag2_record(info)
        self._w.add_metadata(record.name, record.metadata)
        self._w.finish()
        self._file.close()
        metadata.write_metadata_yaml(self.path, info)
        self.closed = True


class RosbagsWriter(_Closing):
    """The same messages through ``rosbags.rosbag2.Writer`` (benchmark and comparison only)."""

    def __init__(self, path, *, compression: str = "zstd", chunk_size: int = 1024 * 1024, custom_data=None):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
        from rosio.cdr import cdr_size
        self._cdr_size = cdr_size
        if chunk_size != 1024 * 1024:
            raise ValueError("rosbags' MCAP writer has a fixed chunk size of 1 MiB")
        self._w = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        elif compression != "none":
            raise ValueError(f"compression={compression!r}: rosbags' MCAP writer has zstd or none")
        for k, v in (custom_data or {}).items():
            self._w.set_custom_data(str(k), str(v))
        self._w.open()
        self._conns: dict = {}
        self.closed = False

    def add_topic(self, name, type_name, qos_profiles_yaml=""):
        from rosbags.rosbag2.metadata import parse_qos
        from rosio import interfaces
        full = interfaces.normalize(type_name)
        if name not in self._conns:
            conn = self._w.add_connection(name, full, msgdef=interfaces.complete_definition(full),
                                          rihs01=interfaces.type_hash(full),
                                          offered_qos_profiles=parse_qos(qos_profiles_yaml))
            self._conns[name] = (conn, full)

    def write(self, topic, data, t_ns=None):
        conn, full = self._conns[topic]
        end = self._cdr_size(full, data)
        self._w.write(conn, time.time_ns() if t_ns is None else int(t_ns), data[:end])

    @property
    def message_count(self):
        return sum(self._w.counts.values())

    def close(self):
        if not self.closed:
            self._w.close()
            self.closed = True


def _writers(names, compare_with):
    from rosio.writer import BagWriter
    known = {"rosio": BagWriter, "mcap": McapLibraryWriter, "rosbags": RosbagsWriter}
    out = {}
    for n in names:
        if n not in known:
            raise SystemExit(f"error: --writers: unknown writer {n!r} (expected rosio, mcap, rosbags)")
        out[n] = known[n]
    if compare_with:
        out["other"] = _load(compare_with, "other_bag").BagWriter
    return out


def _fill(cls, path, msgs):
    w = cls(path)
    for i in range(40):
        w.add_topic(f"/t{i}", "sensor_msgs/msg/JointState")
    t0 = time.process_time()
    for j in range(100):
        for i, b in enumerate(msgs):
            w.write(f"/t{i % 40}", b, j * 500 + i)
    w.close()
    return time.process_time() - t0


def one(cls, msgs) -> float:
    """CPU seconds per message for one bag."""
    with tempfile.TemporaryDirectory() as d:
        return _fill(cls, Path(d) / "b", msgs) / (100 * len(msgs))


def _same_messages(writers, msgs):
    """Every writer's bag, read with rosbags, holds the same (topic, log time, CDR bytes)."""
    from rosbags.rosbag2 import Reader
    seen = {}
    with tempfile.TemporaryDirectory() as d:
        for name, cls in writers.items():
            _fill(cls, Path(d) / name, msgs)
            with Reader(Path(d) / name) as r:
                seen[name] = [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]
    first = next(iter(seen.values()))
    bad = [n for n, s in seen.items() if s != first]
    if bad or len(first) != 100 * len(msgs):
        raise SystemExit(f"error: the bags of {bad or list(seen)} differ from the others")
    return len(first)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--writers", default="rosio", help="comma-separated: rosio, mcap, rosbags (default rosio)")
    p.add_argument("--compare-with", type=Path, default=None, help="another bag.py to time the same way")
    p.add_argument("--reps", type=int, default=6)
    args = p.parse_args(argv)
    writers = _writers([w for w in args.writers.split(",") if w], args.compare_with)
    msgs = [_js_cdr(k) for k in range(500)]
    n = _same_messages(writers, msgs)
    print(f"the {len(writers)} bags hold the same {n} messages (rosbags' reader)")
    res = {k: [] for k in writers}
    for _ in range(args.reps):
        for k, cls in writers.items():
            res[k].append(one(cls, msgs) * 1e6)
    med = {k: statistics.median(v) for k, v in res.items()}
    first = next(iter(med))
    for k, v in res.items():
        # the ratio within one repetition: the writers ran back to back, under about the same load
        ratio = statistics.median(x / y for x, y in zip(v, res[first]))
        print(f"{k}: {min(v):.2f} us/msg best, {med[k]:.2f} median of {len(v)} "
              f"({1e6 / (med[k] * MSGS_PER_STEP_N40):.0f} steps/s of an N = 40 bag); "
              f"{ratio:.2f} x {first} (median of the per-repetition ratios)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
