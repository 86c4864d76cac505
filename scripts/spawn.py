#!/usr/bin/env python3
"""Spawn the node graph of the segmented arm: the beam simulator and N segment nodes.

    python scripts/spawn.py --n 40 --duration 20            # lockstep, shipped gains, domain 0
    python scripts/spawn.py --n 10 --gains DIR --mode realtime --duration 5 --out runs/rt

The implementation is the package :mod:`spawner` (``spawner.main.main``); ``--help`` lists the flags.
Exit status: 0 the run completed (a kill asked for with ``--kill`` is part of the run); 1 the run
ended but something failed on its own (a segment that died unrequested, the arm diverged, a node
that did not stop cleanly); 2 bad input or a refused start (one line naming it; nothing written).
The README's "Exit status of spawn.py" is the one statement of them.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spawner.main import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
