"""The step topics' bytes on the wire: CDR of ``sensor_msgs/JointState``, ROS-free.

Every step topic carries a JointState (``arm.messages``). rclpy turns each one into a Python
message object on the way in and walks one on the way out, and both cost more per step than the
rest of a segment's work (the generated classes validate every field in Python; BENCHMARKS.md,
"Per-step CPU of the nodes"). The nodes therefore take and publish the serialized bytes (raw
subscriptions, ``publish(bytes)``) and convert them here with :mod:`struct`:

* :func:`encode_joint_state` writes the plain little-endian CDR (XCDR1, encapsulation
  ``CDR_LE``) that rclpy's ``serialize_message`` writes for the same fields, byte for byte up to
  the stray bytes after the message that rclpy's buffer may carry (``rosio.cdr.cdr_size``);
* :func:`encode_clock` does the same for the simulator's ``/clock`` (``rosgraph_msgs/Clock``);
* :func:`decode_joint_state` reads it back; for anything it does not read exactly (big-endian
  encapsulation, a truncated buffer, text that is not UTF-8 or holds a NUL) it returns None, and the node falls
  back to rclpy's ``deserialize_message``, so an odd payload is judged exactly as before. A
  payload of a layout read before (every byte but the stamp's and the doubles' the same) is read
  from that layout's template: a dict look-up and one ``unpack`` instead of the walk.

Alignment follows XCDR1: offsets count from the end of the 4-byte encapsulation header, a
length is 4-aligned, the doubles of a non-empty sequence 8-aligned (an empty one adds no
padding). Floats go through ``struct`` as IEEE doubles: the values are bit-identical.
"""

from __future__ import annotations

import struct

__all__ = ["encode_joint_state", "decode_joint_state", "encode_clock", "JointStateFields", "CDR_LE_HEADER"]

#: Encapsulation header of a plain little-endian CDR payload (representation id 0x0001, options 0).
CDR_LE_HEADER = b"\x00\x01\x00\x00"

_STAMP_LEN = struct.Struct("<iII")      # header.stamp.sec, header.stamp.nanosec, len(frame_id) + 1
_U32 = struct.Struct("<I")
_PAD = (b"", b"\x00", b"\x00\x00", b"\x00\x00\x00", b"\x00\x00\x00\x00", b"\x00" * 5, b"\x00" * 6, b"\x00" * 7)
_DOUBLES = {}                            # count -> struct.Struct("<{count}d")


def _doubles(n: int) -> struct.Struct:
    s = _DOUBLES.get(n)
    if s is None:
        s = struct.Struct(f"<{n}d")
        if n <= 64:
            _DOUBLES[n] = s
    return s


class JointStateFields(tuple):
    """What :func:`decode_joint_state` returns: a tuple ``(sec, nanosec, frame_id, name, position,
    velocity, effort)`` (``name`` a list of str, the arrays tuples of float), with named fields."""

    __slots__ = ()

    sec = property(lambda self: self[0])
    nanosec = property(lambda self: self[1])
    frame_id = property(lambda self: self[2])
    name = property(lambda self: self[3])
    position = property(lambda self: self[4])
    velocity = property(lambda self: self[5])
    effort = property(lambda self: self[6])

    @property
    def stamp_ns(self) -> int:
        """``header.stamp`` in integer nanoseconds."""
        return self[0] * 1_000_000_000 + self[1]


def _layout(frame_id: str, names: tuple, counts: tuple):
    """One Struct for every JointState of this frame_id, these names and array lengths: the constant
    bytes between the stamp and the doubles are packed as blobs (``Struct.pack(hdr, sec, nsec, blob0,
    *position, blob1, *velocity, blob2, *effort)``)."""
    fb = frame_id.encode()
    blobs, fmt = [], ["<4siI"]
    cur = bytearray(_U32.pack(len(fb) + 1) + fb + b"\x00")
    p = 8 + len(cur)                     # offset from the end of the encapsulation header (after the stamp: 8)
    cur += _PAD[-p % 4]
    p += -p % 4
    cur += _U32.pack(len(names))
    p += 4
    for nm in names:
        nb = nm.encode()
        pad = -p % 4
        cur += _PAD[pad] + _U32.pack(len(nb) + 1) + nb + b"\x00"
        p += pad + 4 + len(nb) + 1
    for n in counts:
        pad = -p % 4
        cur += _PAD[pad] + _U32.pack(n)
        p += pad + 4
        if n:
            pad = -p % 8
            cur += _PAD[pad]
            p += pad
            blobs.append(bytes(cur))
            fmt.append(f"{len(cur)}s{n}d")
            cur = bytearray()
            p += 8 * n
        else:
            blobs.append(None)
    blobs.append(bytes(cur))
    fmt.append(f"{len(cur)}s")
    return struct.Struct("".join(fmt)), blobs


_LAYOUTS = {}                            # (frame_id, names, counts) -> _layout(...)


def encode_joint_state(sec: int, nanosec: int, frame_id: str, names, position, velocity, effort) -> bytes:
    """The CDR payload (encapsulation header included) of a JointState with these fields.

    The same bytes as rclpy's ``serialize_message`` (its padding bytes are not initialised: here
    they are zero). Layouts (frame_id, names, array lengths) are compiled once and cached.

    Parameters
    ----------
    sec, nanosec : int
        ``header.stamp`` (int32, uint32).
    frame_id : str
        ``header.frame_id``.
    names : sequence of str
    position, velocity, effort : sequence of float
        The arrays (m, m/s, m/s^2 on the step topics).

    Raises
    ------
    struct.error
        A stamp outside int32 / uint32, or an array entry that is not a number.
    """
    counts = (len(position), len(velocity), len(effort))
    key = (frame_id, tuple(names), counts)
    lay = _LAYOUTS.get(key)
    if lay is None:
        lay = _layout(frame_id, key[1], counts)
        if len(_LAYOUTS) < 1024:
            _LAYOUTS[key] = lay
    st, blobs = lay
    b0, b1, b2, b3 = blobs
    # The two layouts of every step (a reading: position and velocity; a command: effort) packed
    # in one call each; any other in general.
    if b2 is None and b0 is not None and b1 is not None and counts[0] == 1 and counts[1] == 1:
        return st.pack(CDR_LE_HEADER, sec, nanosec, b0, position[0], b1, velocity[0], b3)
    if b0 is None and b1 is None and b2 is not None and counts[2] == 1:
        return st.pack(CDR_LE_HEADER, sec, nanosec, b2, effort[0], b3)
    args = [CDR_LE_HEADER, sec, nanosec]
    for blob, arr in zip(blobs, (position, velocity, effort)):
        if blob is not None:
            args.append(blob)
            args.extend(arr)
    args.append(b3)
    return st.pack(*args)


#: payload length -> {length of the first constant run: {its bytes: template}} of the layouts decoded
#: so far (frame_id, names and array lengths); a template is ``(checks, values, slices, frame_id,
#: names)``: ``checks`` the (offset, bytes) of the other constant runs, ``values`` the Struct that
#: reads (sec, nanosec, doubles...) skipping the constant runs, ``slices`` the three arrays in them.
#: The first run (at offset 12, from frame_id's length to the first doubles) holds the names, so
#: one dict look-up tells the layouts of one length apart.
_TEMPLATES: dict = {}
_TEMPLATE_LENGTHS = 256                  # payload lengths with templates
_TEMPLATES_PER_LENGTH = 64


def _template(frame_id: str, names: tuple, counts: tuple):
    """``(size, first run, template)`` of a layout (:func:`_layout`): the bytes a payload of it has
    at every offset but the stamp's and the doubles', with the zero padding
    :func:`encode_joint_state` writes."""
    st, blobs = _layout(frame_id, names, counts)
    runs, fmt, slices = [], ["<4xiI"], []
    p, v = 12, 2                         # payload offset; index in the values (sec, nsec, doubles)
    for blob, n in zip(blobs, counts):
        if blob is None:
            slices.append(slice(0, 0))
            continue
        runs.append((p, blob))
        fmt.append(f"{len(blob)}x{n}d")
        p += len(blob) + 8 * n
        slices.append(slice(v, v + n))
        v += n
    runs.append((p, blobs[3]))
    fmt.append(f"{len(blobs[3])}x")
    values = struct.Struct("".join(fmt))
    assert values.size == st.size
    return st.size, runs[0][1], (tuple(runs[1:]), values, tuple(slices), frame_id, names)


_LOOKED_AT: set = set()                 # (size, frame_id, names, counts) of the payloads _learn has seen
_LOOKED_AT_MAX = 4096


def _learn(f: JointStateFields, size: int) -> None:
    """Make the template of a payload read in full; once per (size, layout): a payload that misses
    its template (rclpy's padding bytes, stray bytes after the message) is not looked at again."""
    counts = (len(f[4]), len(f[5]), len(f[6]))
    key = (size, f[2], tuple(f[3]), counts)
    if key in _LOOKED_AT or len(_LOOKED_AT) >= _LOOKED_AT_MAX or max(counts) > 64:
        return
    _LOOKED_AT.add(key)
    if len(_TEMPLATES) >= _TEMPLATE_LENGTHS and size not in _TEMPLATES:
        return
    tsize, first, tpl = _template(f[2], key[2], counts)
    if tsize != size:                    # stray bytes after the message: always the full reading
        return
    by_first = _TEMPLATES.setdefault(size, {}).setdefault(len(first), {})
    if len(by_first) < _TEMPLATES_PER_LENGTH:
        by_first.setdefault(first, tpl)


_CLOCK = struct.Struct("<4siI")


def encode_clock(sec: int, nanosec: int) -> bytes:
    """The CDR payload of a ``rosgraph_msgs/Clock`` (one ``builtin_interfaces/Time``: int32 sec,
    uint32 nanosec), the simulator's ``/clock`` of every step; byte for byte rclpy's.

    Raises
    ------
    struct.error
        A stamp outside int32 / uint32.
    """
    return _CLOCK.pack(CDR_LE_HEADER, sec, nanosec)


def decode_joint_state(data):
    """The fields of a JointState payload (:class:`JointStateFields`), or None when this reader does
    not decode it exactly (then rclpy's ``deserialize_message`` is the judge).

    A payload whose every byte outside the encapsulation options, the stamp and the doubles equals
    that of a layout read before (same frame_id, names and array lengths, zero padding: what
    :func:`encode_joint_state` writes) is read from that layout's template: the offsets are known,
    and the same fields come out as from the full reading. Anything else gets the full reading,
    which learns the layout.

    Parameters
    ----------
    data : bytes
        The serialized message, encapsulation header included (a raw subscription's sample).
    """
    known = _TEMPLATES.get(len(data))
    if known is not None and data[0] == 0 and data[1] == 1:
        for size, by_first in known.items():
            tpl = by_first.get(data[12:12 + size])
            if tpl is None:
                continue
            for off, blob in tpl[0]:
                if not data.startswith(blob, off):
                    break
            else:
                v = tpl[1].unpack(data)
                s0, s1, s2 = tpl[2]
                return JointStateFields((v[0], v[1], tpl[3], list(tpl[4]), v[s0], v[s1], v[s2]))
    f = _decode_full(data)
    if f is not None:
        _learn(f, len(data))
    return f


def _decode_full(data):
    """:func:`decode_joint_state` field by field (every length and alignment read from the buffer)."""
    end = len(data)
    if end < 16 or data[0] != 0 or data[1] != 1:
        return None
    try:
        sec, nsec, flen = _STAMP_LEN.unpack_from(data, 4)
        p = 16                           # absolute offset; alignment is relative to 4
        if flen < 1 or p + flen > end or data.find(b"\x00", p, p + flen) != p + flen - 1:
            return None      # rclpy's C string would end at an inner NUL: its reading, not ours
        frame_id = data[p:p + flen - 1].decode()
        p += flen
        p += -(p - 4) % 4
        if p + 4 > end:
            return None
        count = _U32.unpack_from(data, p)[0]
        p += 4
        if count > (end - p) // 4:       # every string takes at least its 4-byte length
            return None
        names = []
        for _ in range(count):
            p += -(p - 4) % 4
            if p + 4 > end:
                return None
            ln = _U32.unpack_from(data, p)[0]
            p += 4
            if ln < 1 or p + ln > end or data.find(b"\x00", p, p + ln) != p + ln - 1:
                return None
            names.append(data[p:p + ln - 1].decode())
            p += ln
        arrays = []
        for _ in range(3):
            p += -(p - 4) % 4
            if p + 4 > end:
                return None
            n = _U32.unpack_from(data, p)[0]
            p += 4
            if n:
                p += -(p - 4) % 8
                if p + 8 * n > end:
                    return None
                arrays.append(_doubles(n).unpack_from(data, p))
                p += 8 * n
            else:
                arrays.append(())
    except (struct.error, UnicodeDecodeError):
        return None
    return JointStateFields((sec, nsec, frame_id, names, arrays[0], arrays[1], arrays[2]))
