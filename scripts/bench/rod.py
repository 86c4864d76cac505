"""Cost of the Cosserat rod plant per 10 ms control period against the linear plant (BENCHMARKS.md).

For N = 10, 20, 40 at the default resolution: median wall time of one ``step`` (rod and linear,
interleaved in rounds so that both see the same load), the rod's internal steps, and the time to
build the plant and take its first step in a fresh process with a warm numba cache.

    nice -n 19 .venv/bin/python scripts/bench/rod.py [--periods 200] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

FIRST = """
import time, numpy as np
t0 = time.perf_counter()
from sim.params import ModelSpec
from sim.plant import make_plant
p = make_plant({kind!r}, ModelSpec(n={n}), 0.01, initial_condition="tip-load")
t1 = time.perf_counter()
p.step(np.zeros({n}))
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    from sim.params import ModelSpec
    from sim.plant import make_plant
    rows = []
    for n in (10, 20, 40):
        spec = ModelSpec(n=n)
        rod = make_plant("cosserat", spec, 0.01, initial_condition="tip-load")
        lin = make_plant("linear", spec, 0.01, initial_condition="tip-load")
        u = np.zeros(n)
        rod.step(u)
        times = {"cosserat": [], "linear": []}
        for _ in range(args.rounds):
            for kind, p in (("linear", lin), ("cosserat", rod)):
                t0 = time.perf_counter()
                for _ in range(args.periods):
                    p.step(u)
                times[kind].append((time.perf_counter() - t0) / args.periods)
        first = {}
        for kind in ("linear", "cosserat"):
            r = subprocess.run([sys.executable, "-c", FIRST.format(kind=kind, n=n)], cwd=ROOT, capture_output=True,
                               text=True, check=True)
            first[kind] = [float(v) for v in r.stdout.split()]
        rec = rod.record()
        row = {"n": n, "elements": rec["elements"], "substeps": rec["substeps"],
               "rod_ms_per_period": 1e3 * float(np.median(times["cosserat"])),
               "linear_ms_per_period": 1e3 * float(np.median(times["linear"])),
               "rod_build_s": first["cosserat"][0], "rod_first_step_s": first["cosserat"][1],
               "linear_build_s": first["linear"][0], "linear_first_step_s": first["linear"][1],
               "loadavg": open("/proc/loadavg").read().split()[:3]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    main()
