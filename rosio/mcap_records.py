"""MCAP records as rosio writes and reads them: encoding, chunks, message indexes, the summary.

The byte layouts of the MCAP specification (https://mcap.dev/spec) that the writer
(:mod:`rosio.writer`) and the recovery (:mod:`rosio.reindex`) share: record heads, Message
records, Chunk records (compressed with zstd or lz4, CRC of the uncompressed records), the
Message Index records after every chunk, and everything after the data section (Data End, the
summary section with its offsets, the footer). Pure functions of bytes; no file is opened here.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.records import ChunkIndex, DataEnd, Footer, Metadata, MetadataIndex, Statistics, SummaryOffset

MAGIC = b"\x89MCAP0\r\n"
REC_HEAD = struct.Struct("<BQ")          # opcode, length of the record's content
MSG_HEAD = struct.Struct("<BQHIQQ")      # record head, channel id, sequence, log time, publish time
MSG_KEYS = struct.Struct("<HIQ")         # channel id, sequence, log time (at offset 9 of a message)
CHUNK_HEAD = struct.Struct("<QQQI")      # message start/end time, uncompressed size, uncompressed crc
LE32 = struct.Struct("<I")
LE64 = struct.Struct("<Q")
OP = {"header": 0x01, "footer": 0x02, "schema": 0x03, "channel": 0x04, "message": 0x05, "chunk": 0x06,
      "message_index": 0x07, "chunk_index": 0x08, "attachment": 0x09, "attachment_index": 0x0A,
      "statistics": 0x0B, "metadata": 0x0C, "metadata_index": 0x0D, "summary_offset": 0x0E,
      "data_end": 0x0F}
# the writer's compression names -> the Chunk record's compression field
COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": ""}


def record_bytes(rec) -> bytes:
    """The bytes of one ``mcap.records`` record."""
    rb = RecordBuilder()
    rec.write(rb)
    return rb.end()


def compression_module(kind: str):
    """The library of a Chunk record's ``compression``, imported (``None`` for ``""``).

    A writer loads it when it starts, so that its first chunk runs no import: a stop signal that
    lands while a module's code runs surfaces wrapped by the import machinery (a ``RuntimeError``
    from ``__set_name__``, seen with ``platform`` under ``zstandard``), not as the interrupt the
    writer's caller handles by closing the bag.
    """
    if kind == "zstd":
        import zstandard  # zstandard: only for a zstd chunk
        return zstandard
    if kind == "lz4":
        import lz4.frame  # lz4: only for an lz4 chunk
        return lz4.frame
    return None


def compress(kind: str, body: bytes) -> bytes:
    """``body`` compressed as a Chunk record's ``compression`` (``"zstd"``, ``"lz4"``; else as is)."""
    lib = compression_module(kind)
    return body if lib is None else lib.compress(body)


def decompress(kind: str, data, size: int) -> bytes:
    """The ``size`` uncompressed bytes of a chunk's ``data`` (``ValueError`` for an unknown kind)."""
    if kind == "zstd":
        import zstandard  # zstandard: only for a zstd chunk
        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
    if kind == "lz4":
        import lz4.frame  # lz4: only for an lz4 chunk
        return lz4.frame.decompress(bytes(data))
    if kind == "":
        return bytes(data)
    raise ValueError(f"unknown chunk compression {kind!r}")


def scan(body: bytes, on_record=None):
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
    head, keys = REC_HEAD.unpack_from, MSG_KEYS.unpack_from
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


def chunk_record(body: bytes, compression: str, t_min: int, t_max: int) -> tuple:
    """(record bytes, compressed size) of one Chunk record holding ``body``."""
    data = compress(compression, body)
    comp = compression.encode()
    fixed = CHUNK_HEAD.pack(t_min, t_max, len(body), zlib.crc32(body))
    length = len(fixed) + 4 + len(comp) + 8 + len(data)
    head = b"".join((REC_HEAD.pack(0x06, length), fixed, LE32.pack(len(comp)), comp, LE64.pack(len(data))))
    return head + data, len(data)


def message_indexes(index: dict, start: int) -> tuple:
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
class Chunk:
    """One chunk as it is in the file (or unchunked schema and channel records: ``index`` None)."""
    index: ChunkIndex | None
    counts: dict                 # channel id -> messages
    n: int
    t_min: int | None
    t_max: int | None
    end: int                     # file offset past its message indexes
    records: list | None = field(default=None, repr=False)   # the open list it came from (see BagWriter._write_chunk)
    n_records: int = 0


def chunk_entry(body, index, n, t_min, t_max, chunk: bytes, compressed_size: int, start: int,
                compression: str) -> tuple:
    """(bytes to write at ``start``: the chunk and its message indexes, the Chunk describing them)."""
    mi, offsets = message_indexes(index, start + len(chunk))
    ci = ChunkIndex(message_start_time=t_min, message_end_time=t_max, chunk_start_offset=start,
                    chunk_length=len(chunk), message_index_offsets=offsets, message_index_length=len(mi),
                    compression=compression, compressed_size=compressed_size, uncompressed_size=len(body))
    counts = {cid: len(flat) // 2 for cid, flat in index.items()}
    return chunk + mi, Chunk(ci, counts, n, t_min, t_max, start + len(chunk) + len(mi))


def totals(chunks, extra=()):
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


def file_end(start: int, rosbag2: Metadata, schemas: list, channels: list, chunks: list,
             metadata_indexes: list) -> bytes:
    """Everything from ``start`` to the end of the file.

    The ``rosbag2`` metadata record (``rosbag2``, from :func:`rosio.metadata.rosbag2_record`), Data
    End, the summary section (schemas, channels, statistics, chunk, attachment and metadata
    indexes, summary offsets), the footer and the closing magic.
    """
    meta = record_bytes(rosbag2)
    metadata_indexes = list(metadata_indexes) + [MetadataIndex(offset=start, length=len(meta), name="rosbag2")]
    data_end = record_bytes(DataEnd(data_section_crc=0))
    summary_start = start + len(meta) + len(data_end)
    counts, t_min, t_max = totals(chunks)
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
        offsets.append(SummaryOffset(group_opcode=OP[op], group_start=summary_start + s,
                                     group_length=rb.count - s))
    summary_offset_start = summary_start + rb.count
    for o in offsets:
        o.write(rb)
    summary = rb.end()
    crc = zlib.crc32(struct.pack("<BQQQ", 0x02, 20, summary_start, summary_offset_start), zlib.crc32(summary))
    footer = record_bytes(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                 summary_crc=crc))
    return b"".join((meta, data_end, summary, footer, MAGIC))


def read_record(cls, payload):
    """The ``mcap.records`` record of class ``cls`` whose content is ``payload``."""
    return cls.read(ReadDataStream(io.BytesIO(bytes(payload))))
