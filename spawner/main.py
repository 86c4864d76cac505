"""Spawn the node graph of the segmented arm: the beam simulator and N segment nodes.

    python scripts/spawn.py --n 40 --duration 20            # lockstep, shipped gains, domain 0
    python scripts/spawn.py --n 10 --gains DIR --mode realtime --duration 5 --out runs/rt

Steps: check the gains with ``python -m synthesis check`` (exit 2 on a bad set; with no gains
for N, exit 2 printing the synthesis command, or run it with ``--synthesize``); write a Fast DDS
loopback profile; start the simulator and the segments (one process per segment, or all in one
with ``--layout one-process``); wait for the run (``--duration`` sim seconds; the simulator ends
it); stop everything (SIGINT, then SIGTERM, then SIGKILL after a grace period; no orphans; own
Fast DDS /dev/shm leftovers removed); print the summary and write ``summary.json``, the PNG and
the rosbag2/MCAP bag (written by the recorder) under ``--out``.

The steps live in their modules: :mod:`spawner.settings` (the flags and their checks),
:mod:`spawner.preflight` (gains, domain lock and probe, run directory), :mod:`spawner.runloop`
(start, watch, stop), :mod:`spawner.finish` (summary and exit status).

Exit status: 0 the run completed (an injected ``--kill`` is part of it), 1 the run ended but
something failed on its own, 2 bad input (one line naming it); README.md, "Exit status of spawn.py".
"""

from __future__ import annotations

import sys

from common.blas import pin_blas
from common.cli_errors import pipe_safe_output
from common.errors import SoftArmError
from common.outputs import check_dir_target
from spawner import SPAWN_TOOL
from spawner.preflight import checked_gains, hold_domain
from spawner.progress import Progress
from spawner.runloop import run_graph
from spawner.settings import read_settings

__all__ = ["main", "run"]


def run(argv=None) -> int:
    """The spawner on ``argv`` (default ``sys.argv[1:]``); SoftArmError for a refused start."""
    settings, spec = read_settings(sys.argv[1:] if argv is None else argv)
    # A live progress line on a terminal only: nothing extra when stdout is not a TTY or with
    # --quiet, so the lines tools read stay as they are.
    progress = Progress() if settings.progress else None

    def say(*a, **k):
        if settings.quiet:
            return
        if progress is not None:
            progress.clear()
        print(*a, **k, flush=True)
    check_dir_target(settings.out, SPAWN_TOOL, overwrite=settings.overwrite, replaceable=False)
    with hold_domain(settings):
        gains, digest = checked_gains(settings, spec)
        return run_graph(settings, spec, gains, digest, say, progress)


def main(argv=None) -> int:
    # The spawner replays the run offline (numpy) beside up to 41 node processes on 2 cores: one
    # BLAS thread, as in the nodes (common/blas.py); said here, not left to importing soft_arm.
    pin_blas()
    pipe_safe_output()             # stdout and stderr: `2>&1 | head` puts both in the closed pipe
    try:
        return run(argv)
    except SoftArmError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
