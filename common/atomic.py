"""Atomic output: the one home of "write to a temp path, then rename into place".

A reader never sees a half-written file or a partial directory, and a failure
leaves the previous content (or nothing) behind. Files and directories get the
modes the umask gives (0666 / 0777 minus the umask), as other tools' outputs do,
not the 0600 / 0700 of ``tempfile``. Standard library only.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from common.outputs import write_marker

__all__ = ["atomic_file", "atomic_paths", "atomic_dir", "discard_dir", "write_json_atomic"]


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def atomic_file(path, writer, *, mode: int | None = None, fsync: bool = False) -> Path:
    """Write ``path`` by calling ``writer(f)`` on a binary temp file beside it, then rename.

    Parameters
    ----------
    path : path-like
    writer : callable
        Receives the open binary file object.
    mode : int, optional
        The file's permission bits (e.g. ``0o600`` for a key, ``0o644`` for a bag's files);
        default: 0666 minus the umask.
    fsync : bool
        Flush the content to the disk before the rename (a bag's files: the rename must not
        reach the disk before the data).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name, suffix=".tmp")
    try:
        os.fchmod(fd, (0o666 & ~_umask()) if mode is None else mode)
        with os.fdopen(fd, "wb") as f:
            writer(f)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


@contextlib.contextmanager
def atomic_paths(*paths):
    """Context manager yielding one temp path beside each of ``paths``; all renamed into place on success.

    For writers that want a file name rather than a file object, and for files that belong
    together (a run's ``.npz`` and ``.csv``): nothing is renamed until every one is written, and
    on any exception every temp file is removed and the targets are untouched.
    """
    paths = [Path(p) for p in paths]
    tmps = []
    try:
        for p in paths:
            fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
            os.close(fd)
            tmps.append(tmp)
            os.chmod(tmp, 0o666 & ~_umask())
        yield [Path(t) for t in tmps]
        for tmp, p in zip(tmps, paths):
            os.replace(tmp, p)
    finally:
        for tmp in tmps:
            if os.path.exists(tmp):
                os.unlink(tmp)


def write_json_atomic(path, data) -> Path:
    """Write ``data`` as JSON (indent 1, sorted keys) to ``path`` with :func:`atomic_file`.

    The parent directory is created if missing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=1, sort_keys=True).encode()
    return atomic_file(path, lambda f: f.write(text))


@contextlib.contextmanager
def atomic_dir(out, tool: str | None = None, *, mode: int | None = None):
    """Context manager yielding a sibling temp directory that replaces ``out`` as a whole on success.

    The parent directory must exist. If ``out`` exists it is swapped out and removed only
    after the new directory is in place; on any exception the temp directory is removed and
    ``out`` is untouched. With ``tool``, the output marker (``common.outputs.MARKER``, listing
    the entries written) is added before the rename. Whether ``out`` may be replaced at all
    is the caller's decision (``common.outputs.check_dir_target``), taken before any work.
    ``mode``: the directory's permission bits (``0o700`` for certificates and keys); default
    0777 minus the umask.
    """
    out = Path(out)
    parent = out.parent if str(out.parent) else Path(".")
    tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        os.chmod(tmp, (0o777 & ~_umask()) if mode is None else mode)
        yield tmp
        if tool is not None:
            write_marker(tmp, tool)
        if out.exists():
            old = _set_aside(out)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def discard_dir(path) -> None:
    """Remove the directory ``path`` as a whole: renamed to a hidden sibling first, then deleted.

    A reader (or a process that starts next in its place) sees the old directory whole or not at
    all, never one half-removed, and ``path`` is free as soon as this returns.
    """
    shutil.rmtree(_set_aside(Path(path)), ignore_errors=True)


def _set_aside(path: Path) -> Path:
    """Rename ``path`` into a new hidden sibling directory (returned), so that ``path`` is free."""
    parent = path.parent if str(path.parent) else Path(".")
    old = Path(tempfile.mkdtemp(dir=parent, prefix=f".{path.name}.", suffix=".old"))
    try:
        os.replace(path, old / "d")
    except OSError:
        old.rmdir()
        raise
    return old
