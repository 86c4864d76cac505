"""The spawner of the arm's node graph (``scripts/spawn.py`` is its entry point).

Modules: :mod:`spawner.cli` (flags, checks, the run), :mod:`spawner.supervise` (child
processes, stop, /dev/shm), :mod:`spawner.graph` (the processes of one arm and their
environment), :mod:`spawner.replay` (the offline loop a run is compared with),
:mod:`spawner.summary` (``summary.json``), :mod:`spawner.plot` (``response.png``),
:mod:`spawner.plan` (the deployment plan), :mod:`spawner.tls` (a plan's TLS links and
certificates; ``python -m spawner certs``).

The ROS package's source (``ros2_ws/src/soft_arm``) goes first on ``sys.path``: the spawner
must use the same ``soft_arm`` code (DDS profile, domain lock) as the nodes it starts, which
get that directory on their ``PYTHONPATH``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG_SRC = ROOT / "ros2_ws" / "src" / "soft_arm"
CONFIG = PKG_SRC / "config"
if str(PKG_SRC) not in sys.path:
    sys.path.insert(0, str(PKG_SRC))

__all__ = ["ROOT", "PKG_SRC", "CONFIG", "child_pythonpath"]


def child_pythonpath(existing: str | None = None) -> str:
    """The ``PYTHONPATH`` of a process the spawner (or a test) starts: the package source, the
    project, then ``existing``."""
    return os.pathsep.join([str(PKG_SRC), str(ROOT)] + ([existing] if existing else []))
