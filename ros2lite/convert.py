"""Messages to YAML and YAML values into messages, with ros2cli's conventions.

Output follows ``rosidl_runtime_py.message_to_yaml`` as used by ``ros2 topic echo``: fields in
definition order, nested messages as nested mappings, sequences and arrays as YAML lists
(block style unless ``flow_style``), ``bytes`` as text, numpy scalars as Python numbers, dumped
by PyYAML with ``allow_unicode=True`` and an unlimited line width. Sequences and strings longer
than ``truncate_length`` are cut and end in ``'...'``.

Input follows ``rosidl_runtime_py.set_message_fields`` as used by ``ros2 topic pub`` and
``ros2 service call``: a mapping of field names to values; each value is converted to the type
the field already holds (so ``1`` fills a float64 field), mappings fill nested messages and
lists of mappings fill sequences of messages.
"""

from __future__ import annotations

import array
import re
import sys

import numpy
import yaml

from rosio import interfaces

__all__ = ["message_to_ordereddict", "message_to_yaml", "set_message_fields", "is_message"]

_SEQ_RE = re.compile(r"^sequence<(?P<t>[^,>]+)(?:, *(?P<n>\d+))?>$")
_ARR_RE = re.compile(r"^(?P<t>[^\[]+)\[(?P<n>\d+)\]$")


def is_message(obj) -> bool:
    """True for an rclpy message instance (it knows its own field list)."""
    return hasattr(type(obj), "get_fields_and_field_types") and hasattr(obj, "__slots__")


def _idl_name(t: str) -> str:
    # get_fields_and_field_types spells nested types 'pkg/Type'; ros2cli prints 'pkg/msg/Type'
    t = t.strip()
    if "/" in t and t.count("/") == 1:
        pkg, name = t.split("/")
        return f"{pkg}/msg/{name}"
    return t


def _abbreviate(value, field_type: str) -> str:
    m = _SEQ_RE.match(field_type)
    if m and m.group("n"):
        return (f"<sequence type: {_idl_name(m.group('t'))}[{m.group('n')}], "
                f"length: {len(value)}>")
    if m:
        return f"<sequence type: {_idl_name(m.group('t'))}, length: {len(value)}>"
    m = _ARR_RE.match(field_type)
    if m:
        return f"<array type: {_idl_name(m.group('t'))}[{m.group('n')}]>"
    return "unknown"


def _convert(value, *, field_type=None, truncate_length=None, no_arr=False, no_str=False):
    if isinstance(value, bytes):
        text = "".join(chr(c) for c in value)
        if truncate_length is not None and len(value) > truncate_length:
            text = "".join(chr(c) for c in value[:truncate_length]) + "..."
        return text
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + "..."
        return value
    if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
        if no_arr and field_type is not None:
            return _abbreviate(value, field_type)
        kind = tuple if isinstance(value, tuple) else list
        items = list(value)
        cut = truncate_length is not None and len(items) > truncate_length
        if cut:
            items = items[:truncate_length]
        out = [_convert(v, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
               for v in items]
        if cut:
            out.append("...")
        return kind(out)
    if isinstance(value, dict):
        return {_convert(k): _convert(v, truncate_length=truncate_length, no_arr=no_arr,
                                      no_str=no_str) for k, v in value.items()}
    if isinstance(value, numpy.number):
        return value.item()
    if isinstance(value, numpy.bool_):
        return bool(value)
    if isinstance(value, (bool, int, float)):
        return value
    return message_to_ordereddict(value, truncate_length=truncate_length, no_arr=no_arr,
                                  no_str=no_str)


def message_to_ordereddict(msg, *, truncate_length=None, no_arr=False, no_str=False) -> dict:
    """A dict (insertion-ordered as the definition) of the message's fields, recursively plain."""
    out = {}
    for name, field_type in msg.get_fields_and_field_types().items():
        out[name] = _convert(getattr(msg, name, None), field_type=field_type,
                             truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
    return out


def message_to_yaml(msg, *, truncate_length=None, no_arr=False, no_str=False,
                    flow_style=False) -> str:
    """The YAML text ``ros2 topic echo`` prints for one message (ends with a newline)."""
    return yaml.dump(message_to_ordereddict(msg, truncate_length=truncate_length, no_arr=no_arr,
                                            no_str=no_str),
                     allow_unicode=True, width=sys.maxsize, default_flow_style=flow_style,
                     sort_keys=False)


def _nested_element_type(field_type: str) -> str | None:
    """'pkg/msg/Type' for a sequence/array of messages, else None."""
    m = _SEQ_RE.match(field_type) or _ARR_RE.match(field_type)
    if m and "/" in m.group("t"):
        return _idl_name(m.group("t"))
    return None


def set_message_fields(msg, values) -> None:
    """Fill ``msg`` in place from a mapping (YAML-loaded) of field names to values.

    Raises
    ------
    TypeError
        If ``values`` (or a nested value meant for a message) is not a mapping.
    AttributeError
        If a key names no field of the message.
    ValueError
        If a value cannot be converted to its field's type.
    """
    if values is None:
        return
    if not isinstance(values, dict):
        raise TypeError(f"Value '{values}' is expected to be a dictionary but is a "
                        f"{type(values).__name__}")
    types = msg.get_fields_and_field_types()
    for name, value in values.items():
        if name not in types:
            raise AttributeError(f"'{type(msg).__name__}' object has no attribute '{name}'")
        current = getattr(msg, name)
        element = _nested_element_type(types[name])
        if element is not None:
            if not isinstance(value, list):
                raise ValueError(f"field '{name}' holds messages of type {element}; "
                                 "a list is expected")
            cls = interfaces.get_interface(element)
            new = []
            for item in value:
                sub = cls()
                set_message_fields(sub, item)
                new.append(sub)
        elif isinstance(current, array.array):
            new = array.array(current.typecode, value)
        elif isinstance(current, numpy.ndarray):
            new = numpy.array(value, dtype=current.dtype)
        elif is_message(current):
            new = type(current)()
            set_message_fields(new, value)
        elif type(value) is type(current):
            new = value
        else:
            try:
                new = type(current)(value)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"field '{name}': cannot use {value!r}: {exc}") from None
        setattr(msg, name, new)
