"""The exact length of a CDR payload, walked from the installed message definition.

:func:`cdr_size` compiles, per type, a straight-line function that steps over every field of the
message (sequence and string lengths read from the buffer, alignment as XCDR1 prescribes) without
decoding any value.
"""

from __future__ import annotations

import struct

from rosio import interfaces

__all__ = ["cdr_size", "exact_size_known"]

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


def exact_size_known(type_name: str) -> bool:
    """Whether :func:`cdr_size` can walk ``type_name`` (False for types with ``wstring`` fields).

    Raises
    ------
    LookupError
        If the type is not installed.
    """
    try:
        _sizer(type_name)
    except NotImplementedError:
        return False
    return True
