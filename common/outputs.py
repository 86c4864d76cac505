"""What a command may write over: the one home of the output-target policy.

Every command that writes a directory (``python -m synthesis``, ``python -m sim validate``,
``scripts/spawn.py``, the benchmarks) leaves a marker file :data:`MARKER` in it: the tool, the
project version and the entries it wrote. Before anything is computed the target is classified:

* absent or empty: written;
* holds this tool's marker and only entries the marker lists: replaced atomically
  (``replaceable=True``) or refused (the spawner never replaces a run);
* anything else: refused with one line naming the first foreign entry, unless ``overwrite``.

A file output (``sim simulate --out run.npz``, a benchmark's JSON) is replaced only if it
parses as this tool's own output (:func:`check_file_target`). The current directory and its
ancestors are never replaced. Standard library only.
"""

from __future__ import annotations

import json
from pathlib import Path

from common.errors import OutputExistsError

__all__ = ["MARKER", "version", "marker_doc", "write_marker", "read_marker", "target_state",
           "check_dir_target", "check_file_target", "json_has_tool"]

#: Name of the marker file every written output directory holds.
MARKER = ".softarm.json"


def version() -> str:
    """The installed project version (``"unknown"`` when run from a bare checkout)."""
    from importlib import metadata   # ~70 ms of imports (email, zipfile): only version() needs it
    try:
        return metadata.version("softarm")
    except metadata.PackageNotFoundError:
        return "unknown"


def marker_doc(tool: str, entries=()) -> dict:
    """The marker's content: ``{"tool", "version", "entries"}`` (top-level names written)."""
    return {"tool": tool, "version": version(), "entries": sorted(set(entries) - {MARKER})}


def write_marker(directory, tool: str, entries=None) -> Path:
    """Write the marker into ``directory``; ``entries`` defaults to what is there now."""
    directory = Path(directory)
    if entries is None:
        entries = [p.name for p in directory.iterdir()]
    path = directory / MARKER
    path.write_text(json.dumps(marker_doc(tool, entries), indent=1) + "\n")
    return path


def read_marker(directory) -> dict | None:
    """The marker of ``directory`` as a dict, or None if it is absent or not one of ours."""
    try:
        doc = json.loads((Path(directory) / MARKER).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("tool"), str):
        return None
    if not isinstance(doc.get("entries"), list) or not all(isinstance(e, str) for e in doc["entries"]):
        return None
    return doc


def target_state(path, tool: str):
    """Classify an output directory: ``("absent"|"empty"|"own"|"foreign", detail)``.

    ``detail`` is the first foreign entry (sorted) for ``"foreign"``, or the other tool's
    name when the marker belongs to a different tool.
    """
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return "absent", None
    if not path.is_dir():
        return "foreign", path.name
    entries = sorted(p.name for p in path.iterdir())
    if not entries:
        return "empty", None
    doc = read_marker(path)
    if doc is None:
        return "foreign", entries[0]
    if doc["tool"] != tool:
        return "foreign", f"{MARKER} of {doc['tool']}"
    listed = set(doc["entries"]) | {MARKER}
    for e in entries:
        if e not in listed:
            return "foreign", e
    return "own", None


def _protected(path: Path) -> str | None:
    """Why ``path`` may never be replaced (cwd or an ancestor of it, or /), else None."""
    try:
        p = path.resolve()
        cwd = Path.cwd().resolve()
    except OSError:
        return None
    if p == Path(p.anchor):
        return "is the file-system root"
    if p == cwd or p in cwd.parents:
        return "is the current directory or contains it"
    return None


def check_dir_target(path, tool: str, *, option: str = "--out", overwrite: bool = False,
                     replaceable: bool = True) -> str:
    """Refuse an output directory this tool may not write; returns its state.

    Parameters
    ----------
    path : path-like
    tool : str
        This tool's name, as written into the marker.
    option : str
        The option to name in the message.
    overwrite : bool
        The user asked to replace whatever is there.
    replaceable : bool
        Whether this tool replaces its own earlier output (False: the spawner).

    Raises
    ------
    OutputExistsError
        One line naming the target and its first foreign entry.
    """
    path = Path(path)
    state, detail = target_state(path, tool)
    if state in ("absent", "empty"):
        return state
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"{option} {str(path)!r} exists and is not a directory; nothing written")
    why = _protected(path)
    if why is not None:
        raise OutputExistsError(f"{option} {str(path)!r} {why}; choose a new directory; nothing written")
    if overwrite:
        return state
    if state == "own":
        if replaceable:
            return state
        raise OutputExistsError(f"{option} {str(path)!r} already holds a run of {tool}; choose another "
                                "directory (--overwrite replaces it); nothing written")
    raise OutputExistsError(f"{option} {str(path)!r} holds {detail!r}, which {tool} did not write; "
                            "choose an empty or new directory (--overwrite replaces it); nothing written")


def check_file_target(path, is_own, tool: str, *, option: str = "--out", overwrite: bool = False) -> None:
    """Refuse to replace a file that is not this tool's own output.

    Parameters
    ----------
    path : path-like
    is_own : callable
        ``is_own(path) -> bool``: whether the existing file parses as this tool's output.

    Raises
    ------
    OutputExistsError
    """
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    if path.is_dir():
        raise OutputExistsError(f"{option} {str(path)!r} is a directory; nothing written")
    if overwrite:
        return
    try:
        own = bool(is_own(path))
    except Exception:       # any failure to parse means: not ours
        own = False
    if not own:
        raise OutputExistsError(f"{option} {str(path)!r} exists and is not an output of {tool}; "
                                "choose another path (--overwrite replaces it); nothing written")


def json_has_tool(tool: str):
    """``is_own`` for JSON outputs that carry ``{"tool": tool, ...}`` at the top level."""
    def is_own(path) -> bool:
        doc = json.loads(Path(path).read_text())
        return isinstance(doc, dict) and doc.get("tool") == tool
    return is_own

