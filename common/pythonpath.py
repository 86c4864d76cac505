"""The ``PYTHONPATH`` of a process the project starts: the one home of its order (standard library only).

A child (a node, the ``ros2`` daemon, a check verb) must import this checkout whatever its working
directory, and the nodes the ROS package's source (``ros2_ws/src/soft_arm``) before any installed
copy of ``soft_arm``: the spawner and its nodes then run the same DDS profile and domain code.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["ROOT", "PKG_SRC", "child_pythonpath"]

#: The checkout (the directory that holds ``common/``).
ROOT = Path(__file__).resolve().parents[1]
#: The ROS package's source directory (the one that holds ``soft_arm/``).
PKG_SRC = ROOT / "ros2_ws" / "src" / "soft_arm"


def child_pythonpath(existing: str | None = None, *, root: Path | str | None = None) -> str:
    """The package source, the project, then ``existing`` (the caller's ``PYTHONPATH``, if any).

    ``root``: another checkout of the project (a benchmark that runs an older tree), default this one.
    """
    root = ROOT if root is None else Path(root)
    return os.pathsep.join([str(root / PKG_SRC.relative_to(ROOT)), str(root)] + ([existing] if existing else []))
