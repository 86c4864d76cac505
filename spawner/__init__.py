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
get that directory on their ``PYTHONPATH`` (``common.pythonpath.child_pythonpath``). It is done
here, on import, and not at the entry points: six spawner modules import ``soft_arm`` (lazily,
inside functions), and they are reached from ``scripts/spawn.py``, ``python -m spawner``, the
harness of the tests and benchmarks, and the tests that import ``spawner.plan`` or
``spawner.settings`` directly; an entry point that forgot the edit would silently run an
installed ``soft_arm`` that may be older than the source its nodes run. Every one of those
paths imports this package first, so this is the one place that covers them all.
"""

from __future__ import annotations

import sys

from common.pythonpath import PKG_SRC, ROOT

CONFIG = PKG_SRC / "config"
#: The tool named in a run directory's output marker (``common.outputs``).
SPAWN_TOOL = "scripts/spawn.py"
if str(PKG_SRC) not in sys.path:
    sys.path.insert(0, str(PKG_SRC))

__all__ = ["ROOT", "PKG_SRC", "CONFIG", "SPAWN_TOOL"]
