"""Recovery of a bag whose writer was killed: rewrite its MCAP file from the complete chunks.

After a SIGKILL (or a power cut) a :class:`rosio.writer.BagWriter` leaves no summary, footer or
``metadata.yaml``; the file holds every complete chunk (each was handed to the operating system
when it was complete), possibly followed by part of one. :func:`reindex` (``python -m rosio.bag
reindex DIR``) reads the data section up to the first record that is incomplete or does not decode
(a chunk is checked by decompressing it and comparing its CRC), keeps everything before it,
rebuilds the summary section and replaces the file and ``metadata.yaml`` atomically (temp file +
rename); the messages of the chunk in progress are lost. A complete bag comes out with the same
messages.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Header, Metadata, MetadataIndex, Schema

from common.atomic import atomic_file

from rosio.mcap_records import (CHUNK_HEAD, LE32, LE64, MAGIC, REC_HEAD, chunk_entry, decompress, file_end,
                                read_record, record_bytes, scan, totals)
from rosio.metadata import CUSTOM_DATA_RECORD, bag_info, read_metadata_yaml, rosbag2_record, write_metadata_yaml

__all__ = ["reindex", "ReindexResult"]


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


@dataclass
class _Kept:
    """One chunk that decoded and passed its CRC, as it is in the old file."""
    record: bytes                # the whole Chunk record
    body: bytes                  # its records, uncompressed
    index: dict                  # channel id -> [log time, offset, ...] (see mcap_records.scan)
    n: int
    t_min: int | None
    t_max: int | None
    compression: str
    compressed_size: int


@dataclass
class _Found:
    """What the data section holds up to its first incomplete or undecodable record."""
    header: Header | None = None
    schemas: dict = field(default_factory=dict)    # id -> Schema
    channels: dict = field(default_factory=dict)   # id -> Channel
    custom: dict = field(default_factory=dict)     # the custom-data metadata record's map
    kept: list = field(default_factory=list)       # _Kept, in file order
    complete: bool = False                         # Data End was reached

    def on_record(self, op, payload):  # schema and channel records, also those inside a chunk
        if op == 0x03:
            s = read_record(Schema, payload)
            self.schemas[s.id] = s
        elif op == 0x04:
            c = read_record(Channel, payload)
            self.channels[c.id] = c


def reindex(path) -> ReindexResult:
    """Rewrite a bag's MCAP file from its complete chunks and write a matching metadata.yaml.

    The recovery step for a bag whose writer was killed (SIGKILL, power cut) before
    :meth:`rosio.writer.BagWriter.close`: no summary, footer or metadata.yaml, possibly part of a
    chunk at the end. The data section is read up to the first record that is incomplete or does
    not decode (a chunk is checked by decompressing it and comparing its CRC); everything before it
    is kept, the summary section is rebuilt and the file and metadata.yaml are replaced atomically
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
    mcap_path = _the_mcap_file(bag_dir)
    data = mcap_path.read_bytes()
    if not data.startswith(MAGIC) or len(data) < 17 or data[8] != 0x01:
        raise ValueError(f"{mcap_path}: not an MCAP file (no magic and header)")
    old = read_metadata_yaml(bag_dir)
    found, end = _read_data_section(data)
    dropped = 0 if found.complete else len(data) - end
    custom_data = dict((old or {}).get("custom_data") or found.custom or {})
    parts, info, chunks = _rebuilt_file(mcap_path.name, found, custom_data)
    _replace_file(mcap_path, parts)
    write_metadata_yaml(bag_dir, info)
    counts, _, _ = totals(chunks)
    return ReindexResult(mcap_path, sum(counts.values()), len(chunks), dropped, found.complete)


def _the_mcap_file(bag_dir: Path) -> Path:
    """The bag's single ``.mcap`` file (FileNotFoundError for none, ValueError for several)."""
    files = sorted(bag_dir.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{bag_dir}: no .mcap file (not a bag directory)")
    if len(files) > 1:
        raise ValueError(f"{bag_dir}: {len(files)} .mcap files; only a single-file bag can be reindexed")
    return files[0]


# -- reading the old file -------------------------------------------------------------------------
def _read_data_section(data: bytes) -> tuple[_Found, int]:
    """(what the trusted part of the data section holds, the offset where that part ends)."""
    found = _Found()
    view = memoryview(data)
    pos = 8
    while pos + 9 <= len(data):
        op, length = REC_HEAD.unpack_from(data, pos)
        end = pos + 9 + length
        if end > len(data):
            break                      # the record the writer was writing when it died
        try:
            trusted = _take_record(found, op, view[pos:end])
        except Exception:  # noqa: BLE001  (struct, zstd, lz4, UTF-8 errors: a damaged record ends the data)
            break
        if not trusted:
            break
        pos = end
    return found, pos


def _take_record(found: _Found, op: int, record) -> bool:
    """Add one data-section record to ``found``; False where the data to trust ends (not added)."""
    payload = record[9:]
    if op == 0x01:
        found.header = read_record(Header, payload)
    elif op in (0x03, 0x04):
        found.on_record(op, payload)
    elif op == 0x06:
        kept = _decoded_chunk(found, record)
        if kept is None:
            return False
        found.kept.append(kept)
    elif op == 0x0C:
        m = read_record(Metadata, payload)
        if m.name == CUSTOM_DATA_RECORD:
            found.custom = dict(m.metadata)
    elif op == 0x0F:
        found.complete = True
        return False
    elif op not in (0x07, 0x09, 0x0A, 0x0B, 0x0D):
        return False                  # not a data-section record: the rest is not ours to trust
    return True


def _decoded_chunk(found: _Found, record) -> _Kept | None:
    """The Chunk ``record`` if it decompresses, passes its CRC and its records parse, else None.

    The schema and channel records inside it are added to ``found`` (none of them when its records
    do not parse).
    """
    payload = record[9:]
    _, _, size, crc = CHUNK_HEAD.unpack_from(payload, 0)
    (clen,) = LE32.unpack_from(payload, 28)
    comp = bytes(payload[32:32 + clen]).decode()
    (dlen,) = LE64.unpack_from(payload, 32 + clen)
    if 40 + clen + dlen != len(payload):
        return None
    body = decompress(comp, payload[40 + clen:], size)
    if len(body) != size or (crc and zlib.crc32(body) != crc):
        return None
    schemas, channels = dict(found.schemas), dict(found.channels)
    try:
        index, n, lo, hi = scan(body, found.on_record)
    except ValueError:
        found.schemas, found.channels = schemas, channels
        return None
    return _Kept(bytes(record), body, index, n, lo, hi, comp, dlen)


# -- writing the new file -------------------------------------------------------------------------
def _rebuilt_file(file_name: str, found: _Found, custom_data: dict) -> tuple[list, dict, list]:
    """(the new file as a list of byte strings, its ``bag_info`` mapping, its chunks).

    Header, custom data, every schema and channel unchunked (so that each chunk's channels come
    before it even when they were in a chunk now dropped), the kept chunks, the file's end.
    """
    parts = [MAGIC, record_bytes(found.header or Header(profile="ros2", library="rosio reindex"))]
    metadata_indexes = []
    if custom_data:
        rec = record_bytes(Metadata(name=CUSTOM_DATA_RECORD,
                                    metadata={str(k): str(v) for k, v in custom_data.items()}))
        metadata_indexes.append(MetadataIndex(offset=sum(map(len, parts)), length=len(rec),
                                              name=CUSTOM_DATA_RECORD))
        parts.append(rec)
    parts += [record_bytes(s) for s in found.schemas.values()] + [record_bytes(c) for c in found.channels.values()]
    start = sum(map(len, parts))
    chunks = []
    for k in found.kept:
        blob, done = chunk_entry(k.body, k.index, k.n, k.t_min, k.t_max, k.record, k.compressed_size, start,
                                 k.compression)
        parts.append(blob)
        chunks.append(done)
        start = done.end
    info = _info(file_name, found, chunks, custom_data)
    parts.append(file_end(start, rosbag2_record(info), list(found.schemas.values()),
                          list(found.channels.values()), chunks, metadata_indexes))
    return parts, info, chunks


def _info(file_name: str, found: _Found, chunks: list, custom_data: dict) -> dict:
    """The ``bag_info`` mapping of the new file: every channel found, its messages in the kept chunks."""
    counts, t_min, t_max = totals(chunks)
    by_id = {s.id: s.name for s in found.schemas.values()}
    topics = [(c.topic, by_id.get(c.schema_id, ""), c.metadata.get("offered_qos_profiles", ""),
               c.metadata.get("topic_type_hash", ""), counts.get(c.id, 0)) for c in found.channels.values()]
    return bag_info(file_name, topics, t_min, t_max, custom_data)


def _replace_file(mcap_path: Path, parts: list) -> None:
    """Replace ``mcap_path`` by the concatenation of ``parts``, atomically (temp file, fsync, rename)."""
    def write(fh):
        for p in parts:
            fh.write(p)
    atomic_file(mcap_path, write, mode=0o644, fsync=True)
