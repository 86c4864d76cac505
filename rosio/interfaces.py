"""Interface definitions from the installed packages: the one loader of ``.msg``/``.srv`` files.

The ROS 2 wheels install every interface package's definitions under
``<prefix>/share/<pkg>/{msg,srv,action}/<Type>.{msg,srv,action}`` next to a
``<Type>.json`` type description that holds the RIHS01 type hashes. This module
finds those files (ament index first, then ``sys.prefix/share``), parses the
field lines, builds the ``ros2msg`` "complete message definition" that rosbag2
stores as an MCAP schema, and imports the generated Python classes.

Type names are accepted as ``pkg/msg/Type``, ``pkg/Type`` (a message) or
``pkg/srv/Type``; :func:`normalize` returns the canonical three-part form.
"""

from __future__ import annotations

import importlib
import json
import os
import re
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

__all__ = ["PRIMITIVE_TYPES", "Field", "Constant", "normalize", "share_dirs", "find_definition",
           "definition_text", "parse_definition", "message_fields", "dependencies",
           "complete_definition", "service_definitions", "type_hash", "get_interface", "list_interfaces",
           "DELIMITER"]

PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})
# rosbag2's ros2msg encoding: 80 '=' then 'MSG: pkg/msg/Type' before each dependency.
DELIMITER = "=" * 80
_KINDS = ("msg", "srv", "action")
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class Field:
    """One field line: ``base`` is a primitive or a canonical ``pkg/msg/Type`` name.

    ``array`` is None for a scalar, -1 for an unbounded sequence, ``n`` for ``T[n]``;
    ``upper_bound`` is set for ``T[<=n]``; ``string_bound`` for ``string<=n``.
    """

    name: str
    type_text: str
    base: str
    array: int | None = None
    upper_bound: int | None = None
    string_bound: int | None = None
    default: str | None = None

    @property
    def is_primitive(self) -> bool:
        return self.base in PRIMITIVE_TYPES


@dataclass(frozen=True)
class Constant:
    """A constant line ``type NAME=value`` (value kept as written)."""

    name: str
    type_text: str
    value: str


def normalize(type_name: str, default_kind: str = "msg") -> str:
    """Canonical ``pkg/kind/Type`` form of a type name.

    Raises
    ------
    ValueError
        If the name is not ``pkg/Type`` or ``pkg/{msg,srv,action}/Type``.
    """
    parts = str(type_name).strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], default_kind, parts[1]]
    if (len(parts) != 3 or parts[1] not in _KINDS
            or not all(_NAME_RE.match(p) for p in (parts[0], parts[2]))):
        raise ValueError(f"The passed interface type is invalid: {type_name!r}")
    return "/".join(parts)


def share_dirs() -> list[Path]:
    """Directories that may hold ``<pkg>/<kind>/<Type>.<kind>``: AMENT_PREFIX_PATH, then sys.prefix."""
    dirs: list[Path] = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share")
    for prefix in (sys.prefix, sys.base_prefix):
        dirs.append(Path(prefix) / "share")
    seen: set[Path] = set()
    out = []
    for d in dirs:
        if d not in seen and d.is_dir():
            seen.add(d)
            out.append(d)
    return out


def _package_share(pkg: str) -> Path | None:
    try:
        # ament_index_python: only where the package's share directory is not found beside it
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(pkg))
    except Exception:  # not indexed (or no ament index at all): fall back to a plain scan
        pass
    for d in share_dirs():
        if (d / pkg).is_dir():
            return d / pkg
    return None


@lru_cache(maxsize=None)
def find_definition(type_name: str) -> Path:
    """Path of the ``.msg``/``.srv``/``.action`` file of ``type_name``.

    Raises
    ------
    LookupError
        If no installed package provides it.
    """
    full = normalize(type_name)
    pkg, kind, name = full.split("/")
    share = _package_share(pkg)
    path = share / kind / f"{name}.{kind}" if share is not None else None
    if path is None or not path.is_file():
        raise LookupError(f"Unknown interface '{full}'")
    return path


def definition_text(type_name: str) -> str:
    """The definition file's text, exactly as installed (comments included)."""
    return find_definition(type_name).read_text(encoding="utf-8")


def split_comment(line: str) -> tuple[str, bool]:
    """(the line without its trailing comment, whether it had one).

    A '#' inside a quoted string default/constant value does not start a comment.
    """
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[:i], True
    return line, False


def _strip_comment(line: str) -> str:
    return split_comment(line)[0]


_ARRAY_RE = re.compile(r"^(?P<base>[^\[\]]+)(\[(?P<bound><=)?(?P<n>\d*)\])?$")


def _resolve(base: str, pkg: str) -> str:
    if base in PRIMITIVE_TYPES:
        return base
    if base == "Header":  # ROS 1 shorthand still accepted by rosidl_adapter
        return "std_msgs/msg/Header"
    if "/" in base:
        return normalize(base)
    return f"{pkg}/msg/{base}"


def parse_definition(text: str, pkg: str) -> tuple[list[Field], list[Constant]]:
    """Fields and constants of one ``.msg`` section (no ``---``).

    ``pkg`` resolves unqualified nested types (``Point`` in geometry_msgs).

    Raises
    ------
    ValueError
        On a line that is neither a field nor a constant.
    """
    fields: list[Field] = []
    consts: list[Constant] = []
    for raw in text.splitlines():
        line = _strip_comment(raw).strip()
        if not line:
            continue
        type_text, _, rest = line.partition(" ")
        rest = rest.strip()
        m = _ARRAY_RE.match(type_text)
        if not m or not rest:
            raise ValueError(f"bad definition line: {raw!r}")
        base = m.group("base")
        string_bound = None
        if "<=" in base:  # string<=N
            base, _, sb = base.partition("<=")
            string_bound = int(sb)
        if "=" in rest.split()[0] or (len(rest.split()) > 1 and rest.split()[1].startswith("=")):
            cname, _, value = rest.partition("=")
            consts.append(Constant(cname.strip(), type_text, value.strip()))
            continue
        fname, _, default = rest.partition(" ")
        array = upper = None
        if m.group(2):
            n = m.group("n")
            if m.group("bound"):
                array, upper = -1, int(n)
            else:
                array = int(n) if n else -1
        fields.append(Field(fname, type_text, _resolve(base, pkg), array, upper, string_bound,
                            default.strip() or None))
    return fields, consts


def _sections(type_name: str) -> list[str]:
    return re.split(r"^---[ \t]*$", definition_text(type_name), flags=re.MULTILINE)


def message_fields(type_name: str) -> list[Field]:
    """Fields of a message type (for a ``srv`` use :func:`get_interface` and the Request class)."""
    full = normalize(type_name)
    return parse_definition(definition_text(full), full.split("/")[0])[0]


def dependencies(type_name: str) -> list[str]:
    """Every nested message type of a message, depth first in order of first use, no repeats."""
    out: list[str] = []

    def visit(t: str):
        for f in message_fields(t):
            if not f.is_primitive and f.base not in out:
                out.append(f.base)
                visit(f.base)

    visit(normalize(type_name))
    return out


def complete_definition(type_name: str) -> str:
    """rosbag2's ``ros2msg`` schema: the message's own text, then each dependency after a delimiter.

    See rosbag2 ``docs/message_definition_encoding.md``: the top-level definition first with no
    delimiter; every dependent definition preceded by 80 ``=`` and ``MSG: pkg/msg/Type``.
    """
    full = normalize(type_name)
    parts = [definition_text(full).rstrip("\n")]
    for dep in dependencies(full):
        parts.append(f"{DELIMITER}\nMSG: {dep}\n{definition_text(dep).rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


def service_definitions(type_name: str) -> tuple[str, str]:
    """The ``ros2msg`` definitions of a service's request and response (as :func:`complete_definition`).

    Each is the section's own text, then every message type it uses after the delimiter, so a
    client that decodes ``ros2msg`` schemas (Foxglove) can encode a request and decode the answer.
    """
    full = normalize(type_name, "srv")
    pkg = full.split("/")[0]
    sections = _sections(full)
    if len(sections) != 2:
        raise ValueError(f"{full}: a service definition has two sections")
    out = []
    for text in sections:
        body = text.strip("\n")
        deps: list[str] = []

        def visit(fields):
            for f in fields:
                if not f.is_primitive and f.base not in deps:
                    deps.append(f.base)
                    visit(message_fields(f.base))

        visit(parse_definition(body, pkg)[0])
        parts = [body] + [f"{DELIMITER}\nMSG: {d}\n{definition_text(d).rstrip(chr(10))}" for d in deps]
        out.append("\n".join(parts).strip("\n") + "\n" if body or deps else "")
    return out[0], out[1]


def type_hash(type_name: str) -> str:
    """The RIHS01 type hash from the installed ``<Type>.json``; "" when the file is missing."""
    full = normalize(type_name)
    path = find_definition(full).with_suffix(".json")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return ""
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return entry.get("hash_string", "")
    return ""


def get_interface(type_name: str):
    """The generated Python class (``sensor_msgs.msg.JointState``, ``std_srvs.srv.Trigger``).

    Raises
    ------
    LookupError
        If the package or the type is not installed.
    """
    full = normalize(type_name)
    pkg, kind, name = full.split("/")
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise LookupError(f"Unknown interface '{full}'") from None


def list_interfaces(kind: str | None = None) -> list[str]:
    """Every installed interface of ``kind`` (msg/srv/action, or all), sorted, from the ament index."""
    names: set[str] = set()
    for share in share_dirs():
        index = share / "ament_index" / "resource_index" / "rosidl_interfaces"
        if not index.is_dir():
            continue
        for entry in index.iterdir():
            for line in entry.read_text(encoding="utf-8").splitlines():
                k, _, file = line.strip().partition("/")
                stem, dot, ext = file.rpartition(".")
                if dot and ext == k and (kind is None or k == kind):
                    names.add(f"{entry.name}/{k}/{stem}")
    return sorted(names)
