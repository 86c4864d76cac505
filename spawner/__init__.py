"""The spawner of the arm's node graph (``scripts/spawn.py`` is its entry point).

Modules, in the order of a run: :mod:`spawner.main` (``main``: the steps below in turn),
:mod:`spawner.settings` (the flags, their checks, a plan folded in: one frozen ``Settings``),
:mod:`spawner.preflight` (the gains, the domain lock and probe, the run directory),
:mod:`spawner.processes` (the processes of one arm and their environment), :mod:`spawner.runloop`
(start, watch, stop), :mod:`spawner.finish` (the failures, the summary, the exit status).
Beside them: :mod:`spawner.flags` (flag values a plan reads too), :mod:`spawner.plan` (the
deployment plan), :mod:`spawner.supervise` (child processes, stop, /dev/shm),
:mod:`spawner.progress` (the live line), :mod:`spawner.replay` (the offline loop a run is
compared with), :mod:`spawner.summary` (``summary.json``), :mod:`spawner.plot`
(``response.png``), :mod:`spawner.tls` (a plan's TLS links and certificates; ``python -m
spawner certs``), :mod:`spawner.netns` and :mod:`spawner.harness` (test hosts, an arm started
from Python).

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
#: The tool named in a run directory's output marker (``common.outputs``).
SPAWN_TOOL = "scripts/spawn.py"
if str(PKG_SRC) not in sys.path:
    sys.path.insert(0, str(PKG_SRC))

__all__ = ["ROOT", "PKG_SRC", "CONFIG", "SPAWN_TOOL", "child_pythonpath"]


def child_pythonpath(existing: str | None = None) -> str:
    """The ``PYTHONPATH`` of a process the spawner (or a test) starts: the package source, the
    project, then ``existing``."""
    return os.pathsep.join([str(PKG_SRC), str(ROOT)] + ([existing] if existing else []))
