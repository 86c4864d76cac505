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
complete chunk, possibly followed by part of one. :func:`rosio.reindex.reindex` (``python -m rosio.bag
reindex DIR``) rewrites the MCAP file from its complete chunks and writes ``metadata.yaml``; the
messages of the chunk in progress (at most ``chunk_size`` bytes of records) are lost.
"""

from __future__ import annotations

import atexit
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Header, Metadata, MetadataIndex, Schema
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_ros2 import __version__ as _MCAP_ROS2_VERSION

from rosio import interfaces
from rosio.cdr import cdr_size, exact_size_known
from rosio.mcap_records import (COMPRESSION, MAGIC, MSG_HEAD, Chunk, chunk_entry, chunk_record, compression_module,
                                file_end, record_bytes, scan, totals)
from rosio.metadata import CUSTOM_DATA_RECORD, bag_info, rosbag2_record, write_metadata_yaml

__all__ = ["BagWriter"]

_OPEN_WRITERS: "weakref.WeakSet[BagWriter]" = weakref.WeakSet()


@atexit.register
def _close_open_writers():
    for writer in list(_OPEN_WRITERS):
        try:
            writer.close()
        except Exception:  # exiting anyway; a later writer must still get its chance
            pass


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
        if compression not in COMPRESSION:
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
        self._compression = COMPRESSION[compression]
        compression_module(self._compression)     # now, not inside the first chunk's write (its docstring)
        self._chunk_size = int(chunk_size)
        self._schemas: dict[str, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._topics: dict[str, _Topic] = {}
        self._metadata_indexes: list[MetadataIndex] = []
        head = MAGIC + record_bytes(Header(profile="ros2",
                                       library=f"rosio mcap-ros2-support/{_MCAP_ROS2_VERSION}"))
        if self.custom_data:
            rec = record_bytes(Metadata(name=CUSTOM_DATA_RECORD, metadata=self.custom_data))
            self._metadata_indexes.append(MetadataIndex(offset=len(head), length=len(rec),
                                                        name=CUSTOM_DATA_RECORD))
            head += rec
        self._file = open(self.path / self.file_name, "wb")
        self._file.write(head)
        self._file.flush()
        self._data_start = len(head)
        self._open: list[bytes] = []     # records of the chunk in progress, in order
        self._open_size = 0
        self._chunks: list[Chunk] = []  # what is in the file, in order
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
            rosbag2 ``offered_qos_profiles`` text (see :func:`rosio.metadata.qos_profiles_yaml`); "" when unknown.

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
        exact = exact_size_known(full)   # False with wstring fields: those are written as given
        schema = self._schemas.get(full)
        if schema is None:
            text = interfaces.complete_definition(full)
            schema = Schema(id=len(self._schemas) + 1, name=full, encoding=SchemaEncoding.ROS2,
                            data=text.encode())
            # schema and channel records travel in the chunk of the topic's first messages, so a
            # reader meets them before the messages, also in a file without a summary
            self._open.append(record_bytes(schema))
            self._schemas[full] = schema
        channel = Channel(id=len(self._channels) + 1, topic=name, message_encoding=MessageEncoding.CDR,
                          schema_id=schema.id,
                          metadata={"offered_qos_profiles": qos_profiles_yaml, "topic_type_hash": thash})
        rec = record_bytes(channel)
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
            :func:`rosio.cdr.cdr_size`) are dropped.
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
            # rclpy: only for a message object; rosio imports no rclpy at module level
            from rclpy.serialization import serialize_message
            data = serialize_message(msg_or_bytes)
        if tp.exact:
            end = cdr_size(tp.type_name, data)
            if end != len(data):
                data = memoryview(data)[:end]
        t = time.time_ns() if t_ns is None else int(t_ns)
        rec = b"".join((MSG_HEAD.pack(0x05, 22 + len(data), tp.channel_id, tp.count & 0xFFFFFFFF, t, t),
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
            idx, _, lo, hi = scan(b"".join(pending))
            extra = [(idx, lo, hi)]
        return totals(self._chunks, extra)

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
        index, n, t_min, t_max = scan(body)
        if n == 0 and not final:
            return
        start = self._end()
        if n:
            record, csize = chunk_record(body, self._compression, t_min, t_max)
            blob, done = chunk_entry(body, index, n, t_min, t_max, record, csize, start, self._compression)
        else:  # topics added after the last message: their records stand alone in the data section
            blob, done = body, Chunk(None, {}, 0, None, None, start + len(body))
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
        return bag_info(self.file_name, topics, t_min, t_max, self.custom_data)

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
            tail = file_end(start, rosbag2_record(self.metadata()), list(self._schemas.values()),
                            list(self._channels.values()), self._chunks, self._metadata_indexes)
            f = self._file
            f.seek(start)
            f.write(tail)
            f.truncate()     # anything past the footer is a chunk write that was redone shorter
            f.flush()
            self._file_done = True
            f.close()
        write_metadata_yaml(self.path, self.metadata())
        self._closed = True
        _OPEN_WRITERS.discard(self)

    def _check_open(self):
        if self._closing:
            raise ValueError(f"bag {self.path} is closed")
