"""A rosbag2 writer with MCAP storage: ``<dir>/metadata.yaml`` plus ``<dir>/<dir name>_0.mcap``.

The layout is the one ``ros2 bag record -s mcap`` (Jazzy, metadata version 8) produces, so
``ros2 bag info``, Foxglove, ``rosbags`` and the ``mcap`` tools read it:

* MCAP profile ``ros2``; one schema per type, encoding ``ros2msg``, data = the complete message
  definition (:func:`ros2lite.interfaces.complete_definition`); one channel per topic, message
  encoding ``cdr``, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``;
* a ``rosbag2`` metadata record holding the serialised metadata, written at close;
* ``metadata.yaml`` written last, atomically (temp file + rename).

Messages are written as CDR bytes: either already serialised (``bytes``, e.g. from a raw
subscription or :func:`rclpy.serialization.serialize_message`) or rclpy message objects, which
are serialised here.

A run interrupted by Ctrl-C still leaves a complete bag as long as :meth:`BagWriter.close` runs
(use ``with BagWriter(...)`` or ``try/finally``: SIGINT arrives as KeyboardInterrupt). Writers
still open at interpreter exit are closed by an ``atexit`` hook. Callers that must survive
SIGTERM convert it into an exception (e.g. ``signal.signal(SIGTERM, lambda *a: sys.exit(143))``).
"""

from __future__ import annotations

import atexit
import os
import struct
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_ros2 import __version__ as _MCAP_ROS2_VERSION

from ros2lite import interfaces

__all__ = ["BagWriter", "qos_profiles_yaml", "cdr_size", "METADATA_VERSION"]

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


@dataclass
class _Topic:
    name: str
    type_name: str
    qos: str
    type_hash: str
    channel_id: int
    exact: bool = True
    count: int = 0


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
        MCAP chunk size in bytes.
    custom_data : dict of str to str, optional
        Written to ``custom_data`` in metadata.yaml (e.g. the gain directory's model hash).

    Raises
    ------
    FileExistsError
        If ``path`` exists.
    ValueError
        If ``storage`` or ``compression`` is unknown.
    """

    def __init__(self, path, *, storage: str = "mcap", compression: str = "zstd",
                 chunk_size: int = 1024 * 1024, custom_data: dict | None = None):
        if storage != "mcap":
            raise ValueError(f"storage={storage!r}: only 'mcap' is supported")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise ValueError(f"compression={compression!r}: expected 'zstd', 'lz4' or 'none'")
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"Output folder '{self.path}' already exists.")
        self.path.mkdir(parents=True)
        self.file_name = f"{self.path.name}_0.mcap"
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._file = open(self.path / self.file_name, "wb")
        self._mcap = McapWriter(self._file, chunk_size=chunk_size, compression=comp)
        self._mcap.start(profile="ros2", library=f"ros2lite mcap-ros2-support/{_MCAP_ROS2_VERSION}")
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._closed = False
        _OPEN_WRITERS.add(self)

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
        if full not in self._schemas:
            text = interfaces.complete_definition(full)
            self._schemas[full] = self._mcap.register_schema(full, SchemaEncoding.ROS2, text.encode())
        thash = interfaces.type_hash(full)
        cid = self._mcap.register_channel(
            topic=name, message_encoding=MessageEncoding.CDR, schema_id=self._schemas[full],
            metadata={"offered_qos_profiles": qos_profiles_yaml, "topic_type_hash": thash})
        try:
            _sizer(full)
            exact = True
        except NotImplementedError:  # wstring fields: written as given
            exact = False
        self._topics[name] = _Topic(name, full, qos_profiles_yaml, thash, cid, exact)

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
            Receive/log time in integer nanoseconds (default: wall clock now).

        Raises
        ------
        KeyError
            If the topic was not added.
        ValueError
            If the bytes are shorter than a message of the topic's type.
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
            data = bytes(data) if end == len(data) else bytes(memoryview(data)[:end])
        else:
            data = bytes(data)
        t = time.time_ns() if t_ns is None else int(t_ns)
        self._mcap.add_message(channel_id=tp.channel_id, log_time=t, publish_time=t,
                               sequence=tp.count, data=data)
        tp.count += 1
        self._t_min = t if self._t_min is None else min(self._t_min, t)
        self._t_max = t if self._t_max is None else max(self._t_max, t)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    @property
    def closed(self) -> bool:
        return self._closed

    # -- finishing --------------------------------------------------------------------------
    def metadata(self) -> dict:
        """The ``rosbag2_bagfile_information`` mapping as it stands now."""
        start = self._t_min or 0
        duration = (self._t_max - self._t_min) if self._t_min is not None else 0
        count = self.message_count
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type_name,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos,
                                    "type_description_hash": t.type_hash},
                 "message_count": t.count}
                for t in self._topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{"path": self.file_name,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": count}],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": _ROS_DISTRO,
        }

    def close(self) -> None:
        """Finish the MCAP file (summary, footer), then write metadata.yaml atomically. Idempotent."""
        if self._closed:
            return
        self._closed = True
        _OPEN_WRITERS.discard(self)
        info = self.metadata()
        try:
            self._mcap.add_metadata("rosbag2", {
                "serialized_metadata": yaml.safe_dump(info, sort_keys=False),
                "ROS_DISTRO": _ROS_DISTRO})
            self._mcap.finish()
        finally:
            self._file.close()
        text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False,
                              default_flow_style=False)
        fd, tmp = tempfile.mkstemp(prefix=".metadata.", suffix=".yaml.tmp", dir=self.path)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o644)  # mkstemp makes it private; the bag's other file is not
            os.replace(tmp, self.path / "metadata.yaml")
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def _check_open(self):
        if self._closed:
            raise ValueError(f"bag {self.path} is closed")
