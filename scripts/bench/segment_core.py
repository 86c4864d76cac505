#!/usr/bin/env python3
"""The segment's per-step Python path without ROS, side by side with another checkout.

    .venv/bin/python scripts/bench/segment_core.py [--base /tmp/rt-base] [--reps 7]

One step = own sensor, two neighbour states, the command (``arm.segment.SegmentCore``: message
validation, lockstep bookkeeping, the control law, counters), lockstep path (the one both trees
have). Each tree runs in its own interpreter, alternating, ``--reps`` times; prints the median
microseconds per step of each and their ratio, with the load average.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[2]
CODE = r'''
import math, time
from arm.control_law import SegmentLaw
from arm.segment import SegmentCore
from arm.names import segment_label
DT = 10_000_000
c = SegmentCore(SegmentLaw((-1.0, -10.0, -1.0), (-0.5, -10.0, -0.5), 5, 10, math.inf), DT)
l4, l5, l6 = ([segment_label(i, 10)] for i in (4, 5, 6))
N = 20000
t0 = time.process_time()
for k in range(N):
    c.on_sensor(l5, [0.1], [0.0], [], k * DT, k * 0.01)
    c.on_neighbour(4, l4, [0.1], [0.0], [], k * DT)
    c.on_neighbour(6, l6, [0.1], [0.0], [], k * DT)
    c.try_command()
print((time.process_time() - t0) / N * 1e6)
'''


def once(tree: Path) -> float:
    env = dict(os.environ, PYTHONPATH=child_pythonpath(root=tree))
    # cwd = the tree: ``-c`` puts the working directory first on sys.path, before PYTHONPATH (run
    # from another checkout, both "trees" would otherwise import the same code).
    return float(subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True,
                                check=True, cwd=tree).stdout)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, default=None)
    ap.add_argument("--reps", type=int, default=7)
    a = ap.parse_args()
    trees = [ROOT] + ([a.base.resolve()] if a.base else [])
    res = {str(t): [] for t in trees}
    load = os.getloadavg()[0]
    for r in range(a.reps):
        for t in (trees if r % 2 == 0 else trees[::-1]):
            res[str(t)].append(once(t))
    med = {t: statistics.median(v) for t, v in res.items()}
    out = {"us_per_step_median": med, "reps": a.reps, "loadavg_before": load, "loadavg_after": os.getloadavg()[0]}
    if a.base:
        out["ratio_this_over_base"] = med[str(ROOT)] / med[str(trees[1])]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
