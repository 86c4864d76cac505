"""A rosbag2 writer with MCAP storage: ``<dir>/metadata.yaml`` plus ``<dir>/<dir name>_0.mcap``.

The layout is the one ``ros2 bag record -s mcap`` (Jazzy, metadata version 8) produces, so
``ros2 bag info``, Foxglove, ``rosbags`` and the ``mcap`` tools read it:

* MCAP profile ``ros2``; one schema per type, encoding ``ros2msg``, data = the complete message
  definition (:func:`rosio.interfaces.complete_definition`); one channel per topic, message
  encoding ``cdr``, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``;
* chunked data (zstd or lz4), a message index after every chunk, and at close a ``rosbag2``
  metadata record, the summary section (schemas, channels, statistics, chunk and metadata
  indexes, summary offsets) and the footer;
* ``metadata.yaml`` written last, atomically (temp file + rename).

Messages are written as CDR bytes: either already serialised (``bytes``, e.g. from a raw
subscription or :func:`rclpy.serialization.serialize_message`) or rclpy message objects, which
are serialised here.

Interruptions
-------------
Python runs a signal's handler between two bytecodes, so the ``KeyboardInterrupt`` of a SIGINT
(or the ``SystemExit`` a SIGTERM handler raises) can surface anywhere inside :meth:`BagWriter.write`.
The writer is built so that such an exception never leaves a partial record behind: a message is
encoded completely into one local ``bytes`` object and then committed by a single ``list.append``;
every count, time range and index is derived from the committed records when a chunk is written,
and a chunk is committed by a single ``list.append`` after its bytes are in the file (a chunk
write cut short is redone at the same offset). So a run interrupted by Ctrl-C still leaves a
complete bag holding exactly the messages whose :meth:`~BagWriter.write` was entered and not cut
short before its commit, as long as :meth:`BagWriter.close` runs (use ``with BagWriter(...)`` or
``try/finally``). Writers still open at interpreter exit are closed by an ``atexit`` hook. Callers
that must survive SIGTERM convert it into an exception (e.g.
``signal.signal(SIGTERM, lambda *a: sys.exit(143))``). One writer is used from one thread.

After a SIGKILL (or a power cut) no summary, footer or ``metadata.yaml`` exists. Every chunk is
handed to the operating system as soon as it is complete (no fsync), so the file then holds every
complete chunk, possibly followed by part of one. :func:`reindex` (``python -m rosio.bag
reindex DIR``) rewrites the MCAP file from its complete chunks and writes ``metadata.yaml``; the
messages of the chunk in progress (at most ``chunk_size`` bytes of records) are lost.
"""

from __future__ import annotations

import argparse
import atexit
import io
import os
import struct
import sys
import tempfile
import time
import weakref
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_ros2 import __version__ as _MCAP_ROS2_VERSION

from rosio import interfaces

__all__ = ["BagWriter", "qos_profiles_yaml", "cdr_size", "reindex", "ReindexResult", "METADATA_VERSION"]

METADATA_VERSION = 8  # rosbag2 in ROS 2 Jazzy
_ROS_DISTRO = "jazzy"

_OPEN_WRITERS: "weakref.WeakSet[BagWriter]" = weakref.WeakSet()


@atexit.register
def _close_open_writers():
    for writer in list(_OPEN_WRITERS):
        try:
            writer.close()
        except Exception:  # exiting anyway; a later writer must still get its chance
            pass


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


_PRIM_SIZE = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
              "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8}


def _emit(type_name: str, lines: list, ind: str, depth: int = 0):
    """Append straight-line Python that advances ``p`` (offset past the 4-byte header) over one
    ``type_name`` value in buffer ``b``; ``u`` reads a uint32 at an absolute offset."""
    for f in interfaces.message_fields(type_name):
        seq = f.array is not None and f.array < 0 or f.upper_bound is not None
        fixed = f.array if (f.array is not None and f.array >= 0) else None
        cnt = f"n{depth}"
        if seq:
            lines.append(f"{ind}p += (-p) % 4; {cnt} = u(b, p + 4)[0]; p += 4")
        if f.base in _PRIM_SIZE:
            size = _PRIM_SIZE[f.base]
            if seq:
                lines.append(f"{ind}if {cnt}: p += (-p) % {size} + {size} * {cnt}")
            else:
                lines.append(f"{ind}p += (-p) % {size} + {size * (fixed or 1)}")
            continue
        if f.base == "wstring":
            raise NotImplementedError("wstring")
        loop = seq or fixed is not None
        inner = ind
        if loop:
            lines.append(f"{ind}for _ in range({cnt if seq else fixed}):")
            inner = ind + "    "
        if f.base == "string":
            lines.append(f"{inner}p += (-p) % 4; p += 4 + u(b, p + 4)[0]")
        else:
            start = len(lines)
            _emit(f.base, lines, inner, depth + 1)
            if len(lines) == start:  # an empty nested message still needs a body
                lines.append(f"{inner}pass")


_SIZERS: dict = {}


def _sizer(type_name: str):
    """A compiled ``f(b, u) -> payload end`` for ``type_name`` (cached)."""
    fn = _SIZERS.get(type_name)
    if fn is None:
        lines = ["def _size(b, u):", "    p = 0"]
        _emit(interfaces.normalize(type_name), lines, "    ")
        lines.append("    return p")
        scope: dict = {}
        exec("\n".join(lines), scope)  # generated from the installed .msg definition only
        fn = _SIZERS[type_name] = scope["_size"]
    return fn


_U32 = {0: struct.Struct(">I").unpack_from, 1: struct.Struct("<I").unpack_from}


def cdr_size(type_name: str, data) -> int:
    """Exact length of the CDR payload in ``data`` (encapsulation header included).

    rclpy's ``serialize_message`` on Fast DDS (Jazzy) returns a buffer of the *estimated* size,
    with up to a few stray bytes after the message; strict readers (rosbags) reject those, and
    rosbag2 itself records the exact DDS payload. Walking sequence and string lengths gives the
    true end without decoding the values.

    Raises
    ------
    ValueError
        If ``data`` is shorter than the message it encodes or has an unknown encapsulation.
    """
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError("not a plain CDR payload (encapsulation must be CDR_BE or CDR_LE)")
    try:
        end = 4 + _sizer(type_name)(data, _U32[data[1]])
    except struct.error:
        end = None
    if end is None or end > len(data):
        raise ValueError(f"CDR payload of {len(data)} bytes is shorter than its "
                         f"{type_name} message")
    return end


# -- MCAP records ---------------------------------------------------------------------------------
_MAGIC = b"\x89MCAP0\r\n"
_REC_HEAD = struct.Struct("<BQ")          # opcode, length of the record's content
_MSG_HEAD = struct.Struct("<BQHIQQ")      # record head, channel id, sequence, log time, publish time
_MSG_KEYS = struct.Struct("<HIQ")         # channel id, sequence, log time (at offset 9 of a message)
_CHUNK_HEAD = struct.Struct("<QQQI")      # message start/end time, uncompressed size, uncompressed crc
_LE32 = struct.Struct("<I")
_LE64 = struct.Struct("<Q")
_OP = {"header": 0x01, "footer": 0x02, "schema": 0x03, "channel": 0x04, "message": 0x05, "chunk": 0x06,
       "message_index": 0x07, "chunk_index": 0x08, "attachment": 0x09, "attachment_index": 0x0A,
       "statistics": 0x0B, "metadata": 0x0C, "metadata_index": 0x0D, "summary_offset": 0x0E,
       "data_end": 0x0F}
# custom_data is also written into the MCAP file at open, so that reindex can restore it when a
# killed writer left no metadata.yaml
_CUSTOM_DATA_RECORD = "rosbag2_custom_data"
_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": ""}
# libyaml's emitter writes the same text about 5x faster; close() runs within a stop grace period
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _yaml(data) -> str:
    return yaml.dump(data, Dumper=_DUMPER, sort_keys=False, default_flow_style=False)


def _record(rec) -> bytes:
    """The bytes of one ``mcap.records`` record."""
    rb = RecordBuilder()
    rec.write(rb)
    return rb.end()


def _compress(kind: str, body: bytes) -> bytes:
    if kind == "zstd":
        import zstandard
        return zstandard.compress(body)
    if kind == "lz4":
        import lz4.frame
        return lz4.frame.compress(body)
    return body


def _decompress(kind: str, data, size: int) -> bytes:
    if kind == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
    if kind == "lz4":
        import lz4.frame
        return lz4.frame.decompress(bytes(data))
    if kind == "":
        return bytes(data)
    raise ValueError(f"unknown chunk compression {kind!r}")


def _scan(body: bytes, on_record=None):
    """Index the records of one uncompressed chunk.

    Returns
    -------
    index : dict
        Channel id -> flat list ``[log_time, offset, log_time, offset, ...]`` in record order.
    n, t_min, t_max : int, int or None, int or None
        Number of messages and their log-time range.

    Raises
    ------
    ValueError
        If a record runs past the end of ``body`` or a message record is too short.
    """
    index: dict = {}
    n = 0
    t_min = t_max = None
    pos, end = 0, len(body)
    head, keys = _REC_HEAD.unpack_from, _MSG_KEYS.unpack_from
    while pos < end:
        if pos + 9 > end:
            raise ValueError("a record header runs past the end of the chunk")
        op, length = head(body, pos)
        if pos + 9 + length > end:
            raise ValueError("a record runs past the end of the chunk")
        if op == 0x05:
            if length < 22:
                raise ValueError("a message record shorter than its fixed fields")
            cid, _, t = keys(body, pos + 9)
            lst = index.get(cid)
            if lst is None:
                lst = index[cid] = []
            lst.append(t)
            lst.append(pos)
            n += 1
            if t_min is None or t < t_min:
                t_min = t
            if t_max is None or t > t_max:
                t_max = t
        elif on_record is not None:
            on_record(op, body[pos + 9:pos + 9 + length])
        pos += 9 + length
    return index, n, t_min, t_max


def _chunk_record(body: bytes, compression: str, t_min: int, t_max: int) -> tuple:
    """(record bytes, compressed size) of one Chunk record holding ``body``."""
    data = _compress(compression, body)
    comp = compression.encode()
    fixed = _CHUNK_HEAD.pack(t_min, t_max, len(body), zlib.crc32(body))
    length = len(fixed) + 4 + len(comp) + 8 + len(data)
    head = b"".join((_REC_HEAD.pack(0x06, length), fixed, _LE32.pack(len(comp)), comp, _LE64.pack(len(data))))
    return head + data, len(data)


def _message_indexes(index: dict, start: int) -> tuple:
    """(bytes of the Message Index records of one chunk, {channel id: absolute offset})."""
    parts, offsets, pos = [], {}, start
    for cid, flat in index.items():
        k = len(flat)
        rec = struct.pack(f"<BQHI{k}Q", 0x07, 6 + 8 * k, cid, 8 * k, *flat)
        offsets[cid] = pos
        pos += len(rec)
        parts.append(rec)
    return b"".join(parts), offsets


@dataclass
class _Chunk:
    """One chunk as it is in the file (or unchunked schema and channel records: ``index`` None)."""
    index: ChunkIndex | None
    counts: dict                 # channel id -> messages
    n: int
    t_min: int | None
    t_max: int | None
    end: int                     # file offset past its message indexes
    records: list | None = field(default=None, repr=False)   # the open list it came from (see _write_chunk)
    n_records: int = 0


def _chunk_entry(body, index, n, t_min, t_max, record: bytes, compressed_size: int, start: int,
                 compression: str) -> tuple:
    """(bytes to write at ``start``: the chunk and its message indexes, the _Chunk describing them)."""
    mi, offsets = _message_indexes(index, start + len(record))
    ci = ChunkIndex(message_start_time=t_min, message_end_time=t_max, chunk_start_offset=start,
                    chunk_length=len(record), message_index_offsets=offsets, message_index_length=len(mi),
                    compression=compression, compressed_size=compressed_size, uncompressed_size=len(body))
    counts = {cid: len(flat) // 2 for cid, flat in index.items()}
    return record + mi, _Chunk(ci, counts, n, t_min, t_max, start + len(record) + len(mi))


def _totals(chunks, extra=()):
    """Per-channel counts and the log-time range over chunks (and extra ``(index, t_min, t_max)``)."""
    counts: dict = {}
    t_min = t_max = None
    parts = [(c.counts, c.t_min, c.t_max) for c in chunks if c.n]
    parts += [({cid: len(f) // 2 for cid, f in idx.items()}, lo, hi) for idx, lo, hi in extra if idx]
    for cnt, lo, hi in parts:
        for cid, k in cnt.items():
            counts[cid] = counts.get(cid, 0) + k
        t_min = lo if t_min is None else min(t_min, lo)
        t_max = hi if t_max is None else max(t_max, hi)
    return counts, t_min, t_max


def _bag_info(file_name: str, topics: list, t_min, t_max, custom_data: dict) -> dict:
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
        "ros_distro": _ROS_DISTRO,
    }


def _file_end(start: int, info: dict, schemas: list, channels: list, chunks: list,
              metadata_indexes: list) -> bytes:
    """Everything from ``start`` to the end of the file.

    The ``rosbag2`` metadata record, Data End, the summary section (schemas, channels, statistics,
    chunk, attachment and metadata indexes, summary offsets), the footer and the closing magic.
    """
    meta = _record(Metadata(name="rosbag2", metadata={
        "serialized_metadata": _yaml(info), "ROS_DISTRO": _ROS_DISTRO}))
    metadata_indexes = list(metadata_indexes) + [MetadataIndex(offset=start, length=len(meta), name="rosbag2")]
    data_end = _record(DataEnd(data_section_crc=0))
    summary_start = start + len(meta) + len(data_end)
    counts, t_min, t_max = _totals(chunks)
    stats = Statistics(message_count=sum(counts.values()), schema_count=len(schemas),
                       channel_count=len(channels), attachment_count=0,
                       metadata_count=len(metadata_indexes),
                       chunk_count=sum(1 for c in chunks if c.index is not None),
                       message_start_time=t_min or 0, message_end_time=t_max or 0,
                       channel_message_counts=counts)
    rb = RecordBuilder()
    offsets = []
    groups = (("schema", schemas), ("channel", channels), ("statistics", [stats]),
              ("chunk_index", [c.index for c in chunks if c.index is not None]),
              ("attachment_index", []), ("metadata_index", metadata_indexes))
    for op, records in groups:
        s = rb.count
        for r in records:
            r.write(rb)
        offsets.append(SummaryOffset(group_opcode=_OP[op], group_start=summary_start + s,
                                     group_length=rb.count - s))
    summary_offset_start = summary_start + rb.count
    for o in offsets:
        o.write(rb)
    summary = rb.end()
    crc = zlib.crc32(struct.pack("<BQQQ", 0x02, 20, summary_start, summary_offset_start), zlib.crc32(summary))
    footer = _record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                            summary_crc=crc))
    return b"".join((meta, data_end, summary, footer, _MAGIC))


def _write_metadata_yaml(bag_dir: Path, info: dict) -> None:
    """metadata.yaml, atomically: a reader sees the old file, none, or the whole new one."""
    text = _yaml({"rosbag2_bagfile_information": info})
    fd, tmp = tempfile.mkstemp(prefix=".metadata.", suffix=".yaml.tmp", dir=bag_dir)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; the bag's other file is not
        os.replace(tmp, bag_dir / "metadata.yaml")
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@dataclass
class _Topic:
    name: str
    type_name: str
    qos: str
    type_hash: str
    channel_id: int
    exact: bool = True
    count: int = 0               # the next sequence number (the counts in the bag come from its records)


class BagWriter:
    """Write one rosbag2 directory with a single MCAP file.

    Parameters
    ----------
    path : str or Path
        The bag directory; must not exist yet (as with ``ros2 bag record -o``).
    storage : str
        Only ``"mcap"``.
    compression : str
        MCAP chunk compression: ``"zstd"`` (default, as rosbag2's MCAP plugin), ``"lz4"`` or ``"none"``.
    chunk_size : int
        MCAP chunk size in bytes (uncompressed records): a chunk is written once it reaches this
        size. After a SIGKILL, at most this much of the newest records is lost.
    custom_data : dict of str to str, optional
        Written to ``custom_data`` in metadata.yaml (e.g. the gain directory's model hash).

    Raises
    ------
    FileExistsError
        If ``path`` exists.
    ValueError
        If ``storage``, ``compression`` or ``chunk_size`` is invalid.

    Notes
    -----
    An exception raised inside :meth:`write` or :meth:`close` by a signal handler leaves the
    writer consistent (see the module docstring); :meth:`close` may then be called again.
    """

    def __init__(self, path, *, storage: str = "mcap", compression: str = "zstd",
                 chunk_size: int = 1024 * 1024, custom_data: dict | None = None):
        if storage != "mcap":
            raise ValueError(f"storage={storage!r}: only 'mcap' is supported")
        if compression not in _COMPRESSION:
            raise ValueError(f"compression={compression!r}: expected 'zstd', 'lz4' or 'none'")
        if not int(chunk_size) >= 1:
            raise ValueError(f"chunk_size={chunk_size!r}: must be >= 1 byte")
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"Output folder '{self.path}' already exists.")
        self.path.mkdir(parents=True)
        try:
            self._start(custom_data, compression, chunk_size)
        except BaseException:
            # An exception here (a signal's KeyboardInterrupt too) leaves no half-made bag behind:
            # the caller never got a writer that could close it.
            f = getattr(self, "_file", None)
            if f is not None:
                f.close()
            for child in self.path.iterdir():
                child.unlink()
            self.path.rmdir()
            raise
        _OPEN_WRITERS.add(self)

    def _start(self, custom_data, compression, chunk_size):
        self.file_name = f"{self.path.name}_0.mcap"
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._compression = _COMPRESSION[compression]
        self._chunk_size = int(chunk_size)
        self._schemas: dict[str, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._topics: dict[str, _Topic] = {}
        self._metadata_indexes: list[MetadataIndex] = []
        head = _MAGIC + _record(Header(profile="ros2",
                                       library=f"rosio mcap-ros2-support/{_MCAP_ROS2_VERSION}"))
        if self.custom_data:
            rec = _record(Metadata(name=_CUSTOM_DATA_RECORD, metadata=self.custom_data))
            self._metadata_indexes.append(MetadataIndex(offset=len(head), length=len(rec),
                                                        name=_CUSTOM_DATA_RECORD))
            head += rec
        self._file = open(self.path / self.file_name, "wb")
        self._file.write(head)
        self._file.flush()
        self._data_start = len(head)
        self._open: list[bytes] = []     # records of the chunk in progress, in order
        self._open_size = 0
        self._chunks: list[_Chunk] = []  # what is in the file, in order
        self._closing = False            # close() has begun: no more writes
        self._file_done = False          # the MCAP file is complete and closed
        self._closed = False

    # -- context manager --------------------------------------------------------------------
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # -- topics and messages ----------------------------------------------------------------
    def add_topic(self, name: str, type_name: str, qos_profiles_yaml: str = "") -> None:
        """Register a topic; its type's definition comes from the installed interface packages.

        Parameters
        ----------
        name : str
            Absolute topic name (``/arm/segment_07/state``).
        type_name : str
            ``pkg/msg/Type`` (``pkg/Type`` accepted).
        qos_profiles_yaml : str
            rosbag2 ``offered_qos_profiles`` text (see :func:`qos_profiles_yaml`); "" when unknown.

        Raises
        ------
        ValueError
            If the topic is already registered with another type, or the name is not absolute.
        LookupError
            If the type is not installed.
        """
        self._check_open()
        if not name.startswith("/"):
            raise ValueError(f"topic={name!r}: must be an absolute name")
        full = interfaces.normalize(type_name)
        if name in self._topics:
            if self._topics[name].type_name != full:
                raise ValueError(f"topic={name!r}: already registered as {self._topics[name].type_name}")
            return
        thash = interfaces.type_hash(full)
        try:
            _sizer(full)
            exact = True
        except NotImplementedError:  # wstring fields: written as given
            exact = False
        schema = self._schemas.get(full)
        if schema is None:
            text = interfaces.complete_definition(full)
            schema = Schema(id=len(self._schemas) + 1, name=full, encoding=SchemaEncoding.ROS2,
                            data=text.encode())
            # schema and channel records travel in the chunk of the topic's first messages, so a
            # reader meets them before the messages, also in a file without a summary
            self._open.append(_record(schema))
            self._schemas[full] = schema
        channel = Channel(id=len(self._channels) + 1, topic=name, message_encoding=MessageEncoding.CDR,
                          schema_id=schema.id,
                          metadata={"offered_qos_profiles": qos_profiles_yaml, "topic_type_hash": thash})
        rec = _record(channel)
        self._open.append(rec)
        self._open_size += len(rec)
        self._channels[channel.id] = channel
        self._topics[name] = _Topic(name, full, qos_profiles_yaml, thash, channel.id, exact)

    def write(self, topic: str, msg_or_bytes, t_ns: int | None = None) -> None:
        """Append one message.

        Parameters
        ----------
        topic : str
            A topic registered with :meth:`add_topic`.
        msg_or_bytes : bytes or rclpy message
            CDR bytes (with the 4-byte encapsulation header, as rclpy serialises) or a message
            object of the topic's type. Bytes past the end of the message (see
            :func:`cdr_size`) are dropped.
        t_ns : int, optional
            Receive/log time in integer nanoseconds, 0 <= t_ns < 2**64 (default: wall clock now).

        Raises
        ------
        KeyError
            If the topic was not added.
        ValueError
            If the bytes are shorter than a message of the topic's type, or the bag is closed.
        struct.error
            If ``t_ns`` is out of range.
        """
        self._check_open()
        tp = self._topics.get(topic)
        if tp is None:
            raise KeyError(f"topic {topic!r} was not added to the bag")
        if isinstance(msg_or_bytes, (bytes, bytearray, memoryview)):
            data = msg_or_bytes
        else:
            from rclpy.serialization import serialize_message
            data = serialize_message(msg_or_bytes)
        if tp.exact:
            end = cdr_size(tp.type_name, data)
            if end != len(data):
                data = memoryview(data)[:end]
        t = time.time_ns() if t_ns is None else int(t_ns)
        rec = b"".join((_MSG_HEAD.pack(0x05, 22 + len(data), tp.channel_id, tp.count & 0xFFFFFFFF, t, t),
                        data))
        # The commit: one C call, so an exception from a signal handler comes before it (the
        # message is not in the bag) or after it (it is), never in the middle of a record.
        self._open.append(rec)
        tp.count += 1
        self._open_size += len(rec)
        if self._open_size >= self._chunk_size:
            self._write_chunk()

    @property
    def message_count(self) -> int:
        """Messages in the bag so far (committed by :meth:`write`)."""
        counts, _, _ = self._counts()
        return sum(counts.values())

    @property
    def closed(self) -> bool:
        return self._closed

    # -- chunks -----------------------------------------------------------------------------
    def _end(self) -> int:
        """File offset past the last chunk in the file."""
        return self._chunks[-1].end if self._chunks else self._data_start

    def _pending(self) -> list:
        """The records not yet in a chunk in the file."""
        last = self._chunks[-1] if self._chunks else None
        if last is not None and last.records is self._open:
            return self._open[last.n_records:]
        return self._open

    def _counts(self):
        """Per-channel message counts and log-time range of everything committed."""
        pending = self._pending()
        extra = []
        if pending:
            idx, _, lo, hi = _scan(b"".join(pending))
            extra = [(idx, lo, hi)]
        return _totals(self._chunks, extra)

    def _write_chunk(self, final: bool = False) -> None:
        """Write the open records as one chunk (with ``final``: also records without messages)."""
        last = self._chunks[-1] if self._chunks else None
        if last is not None and last.records is self._open:
            # The chunk is in the file, but an exception came before the open list was reset:
            # keep only what was appended after it.
            self._open = self._open[last.n_records:]
            self._open_size = sum(map(len, self._open))
            last.records = None
        recs = self._open
        n_records = len(recs)
        if not n_records:
            return
        body = b"".join(recs)
        index, n, t_min, t_max = _scan(body)
        if n == 0 and not final:
            return
        start = self._end()
        if n:
            record, csize = _chunk_record(body, self._compression, t_min, t_max)
            blob, done = _chunk_entry(body, index, n, t_min, t_max, record, csize, start, self._compression)
        else:  # topics added after the last message: their records stand alone in the data section
            blob, done = body, _Chunk(None, {}, 0, None, None, start + len(body))
        done.records, done.n_records = recs, n_records
        f = self._file
        f.seek(start)        # after a write cut short, the same offset again
        f.write(blob)
        f.flush()            # to the OS: a SIGKILL from now on loses nothing of this chunk
        self._chunks.append(done)   # the commit
        self._open = []             # an exception before this line is handled at the top
        self._open_size = 0
        done.records = None

    # -- finishing --------------------------------------------------------------------------
    def metadata(self) -> dict:
        """The ``rosbag2_bagfile_information`` mapping as it stands now."""
        counts, t_min, t_max = self._counts()
        topics = [(t.name, t.type_name, t.qos, t.type_hash, counts.get(t.channel_id, 0))
                  for t in self._topics.values()]
        return _bag_info(self.file_name, topics, t_min, t_max, self.custom_data)

    def close(self) -> None:
        """Finish the MCAP file (last chunk, summary, footer), then write metadata.yaml atomically.

        Idempotent; a close cut short by an exception is completed by the next call (or the
        ``atexit`` hook).
        """
        if self._closed:
            return
        self._closing = True
        if not self._file_done:
            self._write_chunk(final=True)
            start = self._end()
            tail = _file_end(start, self.metadata(), list(self._schemas.values()),
                             list(self._channels.values()), self._chunks, self._metadata_indexes)
            f = self._file
            f.seek(start)
            f.write(tail)
            f.truncate()     # anything past the footer is a chunk write that was redone shorter
            f.flush()
            self._file_done = True
            f.close()
        _write_metadata_yaml(self.path, self.metadata())
        self._closed = True
        _OPEN_WRITERS.discard(self)

    def _check_open(self):
        if self._closing:
            raise ValueError(f"bag {self.path} is closed")


# -- recovery -------------------------------------------------------------------------------------
@dataclass
class ReindexResult:
    """What :func:`reindex` kept.

    Attributes
    ----------
    path : Path
        The MCAP file rewritten.
    messages, chunks : int
        Messages and chunks in the rewritten file.
    dropped_bytes : int
        Bytes after the last complete record that were dropped (an incomplete chunk); 0 for a
        file that was complete.
    complete : bool
        Whether the data section was complete (the writer was closed).
    """
    path: Path
    messages: int
    chunks: int
    dropped_bytes: int
    complete: bool


def _read(cls, payload):
    return cls.read(ReadDataStream(io.BytesIO(bytes(payload))))


def reindex(path) -> ReindexResult:
    """Rewrite a bag's MCAP file from its complete chunks and write a matching metadata.yaml.

    The recovery step for a bag whose writer was killed (SIGKILL, power cut) before
    :meth:`BagWriter.close`: no summary, footer or metadata.yaml, possibly part of a chunk at
    the end. The data section is read up to the first record that is incomplete or does not
    decode (a chunk is checked by decompressing it and comparing its CRC); everything before it is
    kept, the summary section is rebuilt and the file and metadata.yaml are replaced atomically
    (temp file + rename). A complete bag comes out with the same messages. ``custom_data`` is
    kept from metadata.yaml if present, else taken from the file.

    Parameters
    ----------
    path : str or Path
        The bag directory (one ``.mcap`` file).

    Returns
    -------
    ReindexResult

    Raises
    ------
    FileNotFoundError
        If ``path`` holds no MCAP file.
    ValueError
        If it holds several, or the file does not start with the MCAP magic and header.
    """
    bag_dir = Path(path)
    files = sorted(bag_dir.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{bag_dir}: no .mcap file (not a bag directory)")
    if len(files) > 1:
        raise ValueError(f"{bag_dir}: {len(files)} .mcap files; only a single-file bag can be reindexed")
    mcap_path = files[0]
    data = mcap_path.read_bytes()
    if not data.startswith(_MAGIC) or len(data) < 17 or data[8] != 0x01:
        raise ValueError(f"{mcap_path}: not an MCAP file (no magic and header)")
    old = None
    try:
        old = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        pass
    view = memoryview(data)
    header = None
    schemas: dict = {}
    channels: dict = {}
    custom = {}
    kept = []          # (chunk record bytes, body, index, n, t_min, t_max, compression, compressed size)
    complete = False

    def on_record(op, payload):  # schema and channel records inside a chunk
        if op == 0x03:
            s = _read(Schema, payload)
            schemas[s.id] = s
        elif op == 0x04:
            c = _read(Channel, payload)
            channels[c.id] = c

    pos = 8
    while pos + 9 <= len(data):
        op, length = _REC_HEAD.unpack_from(data, pos)
        end = pos + 9 + length
        if end > len(data):
            break                      # the record the writer was writing when it died
        payload = view[pos + 9:end]
        try:
            if op == 0x01:
                header = _read(Header, payload)
            elif op in (0x03, 0x04):
                on_record(op, payload)
            elif op == 0x06:
                t_lo, t_hi, size, crc = _CHUNK_HEAD.unpack_from(payload, 0)
                (clen,) = _LE32.unpack_from(payload, 28)
                comp = bytes(payload[32:32 + clen]).decode()
                (dlen,) = _LE64.unpack_from(payload, 32 + clen)
                if 40 + clen + dlen != length:
                    break
                body = _decompress(comp, payload[40 + clen:], size)
                if len(body) != size or (crc and zlib.crc32(body) != crc):
                    break
                found_s, found_c = dict(schemas), dict(channels)
                try:
                    index, n, lo, hi = _scan(body, on_record)
                except ValueError:
                    schemas.clear(), schemas.update(found_s)
                    channels.clear(), channels.update(found_c)
                    break
                kept.append((bytes(view[pos:end]), body, index, n, lo, hi, comp, dlen))
            elif op == 0x0C:
                m = _read(Metadata, payload)
                if m.name == _CUSTOM_DATA_RECORD:
                    custom = dict(m.metadata)
            elif op == 0x0F:
                complete = True
                break
            elif op not in (0x07, 0x09, 0x0A, 0x0B, 0x0D):
                break                  # not a data-section record: the rest is not ours to trust
        except Exception:  # noqa: BLE001  (struct, zstd, lz4, UTF-8 errors: a damaged record ends the data)
            break
        pos = end
    dropped = 0 if complete else len(data) - pos

    # The new file: header, custom data, every schema and channel unchunked (so that each chunk's
    # channels come before it even when they were in a chunk now dropped), the kept chunks.
    parts = [_MAGIC, _record(header or Header(profile="ros2", library="rosio reindex"))]
    custom_data = dict((old or {}).get("custom_data") or custom or {})
    metadata_indexes = []
    if custom_data:
        rec = _record(Metadata(name=_CUSTOM_DATA_RECORD, metadata={str(k): str(v) for k, v in custom_data.items()}))
        metadata_indexes.append(MetadataIndex(offset=sum(map(len, parts)), length=len(rec),
                                              name=_CUSTOM_DATA_RECORD))
        parts.append(rec)
    parts += [_record(s) for s in schemas.values()] + [_record(c) for c in channels.values()]
    start = sum(map(len, parts))
    chunks = []
    for record, body, index, n, lo, hi, comp, dlen in kept:
        blob, done = _chunk_entry(body, index, n, lo, hi, record, dlen, start, comp)
        parts.append(blob)
        chunks.append(done)
        start = done.end
    counts, t_min, t_max = _totals(chunks)
    by_id = {s.id: s.name for s in schemas.values()}
    topics = [(c.topic, by_id.get(c.schema_id, ""), c.metadata.get("offered_qos_profiles", ""),
               c.metadata.get("topic_type_hash", ""), counts.get(c.id, 0)) for c in channels.values()]
    info = _bag_info(mcap_path.name, topics, t_min, t_max, custom_data)
    parts.append(_file_end(start, info, list(schemas.values()), list(channels.values()), chunks,
                           metadata_indexes))
    fd, tmp = tempfile.mkstemp(prefix=f".{mcap_path.name}.", suffix=".tmp", dir=bag_dir)
    try:
        with os.fdopen(fd, "wb") as fh:
            for p in parts:
                fh.write(p)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, mcap_path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _write_metadata_yaml(bag_dir, info)
    return ReindexResult(mcap_path, sum(counts.values()), len(chunks), dropped, complete)


def main(argv=None) -> int:
    """``python -m rosio.bag reindex DIR``: 0 done, 2 not a bag (one line on stderr)."""
    parser = argparse.ArgumentParser(
        prog="python -m rosio.bag",
        description="Tools for the rosbag2/MCAP bags rosio writes.")
    verbs = parser.add_subparsers(dest="verb", required=True)
    r = verbs.add_parser("reindex", help="make a bag whose writer was killed readable again: rewrite "
                                         "its MCAP file from the complete chunks and write metadata.yaml")
    r.add_argument("bag", help="the bag directory")
    args = parser.parse_args(argv)
    try:
        res = reindex(args.bag)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    what = ("the data section was complete" if res.complete
            else f"dropped {res.dropped_bytes} bytes of an incomplete chunk")
    print(f"{res.path}: {res.messages} messages in {res.chunks} chunks; {what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
