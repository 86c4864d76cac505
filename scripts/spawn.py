#!/usr/bin/env python3
"""Spawn the node graph of the segmented arm: the beam simulator and N segment nodes.

    python scripts/spawn.py --n 40 --duration 20            # lockstep, shipped gains, domain 0
    python scripts/spawn.py --n 10 --gains DIR --mode realtime --duration 5 --out runs/rt

The implementation is the package :mod:`spawner` (``spawner.main.main``); ``--help`` lists the flags.
Exit status: 0 success, 2 bad input or a refused start (one line naming it; nothing written),
1 the run ended but a node failed or the arm diverged.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spawner.main import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
