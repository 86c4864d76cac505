#!/usr/bin/env python3
"""The simulator's step with switch times (real time): the table against the cut method (no ROS).

    .venv/bin/python scripts/bench/switch_step.py [--reps 7] [--number 2000] [--n 10 40]

Per N: the linear plant's step without switch times (``Ad x + Bd u``, what lockstep does), with
switch times on the actuator grid from the table (``LinearPlant.prepare_switch_grid``, h = 0.1 ms
at dt = 10 ms), the same times through the cut method (one exact ZOH per piece, matrices cached),
and the core's bookkeeping of a real-time step (N arrivals -> switch times, recorded). The switch
times are those of commands arriving uniformly in the period (every segment's in). Cases run
interleaved; prints the median over ``--reps`` of microseconds per step (CPU time), the ratios,
the table's build time and the load average; ``--json`` writes them.
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from arm.simulator_core import SimulatorCore  # noqa: E402
from sim.params import ModelSpec  # noqa: E402
from sim.plant import LinearPlant  # noqa: E402

DT, H = 0.01, 1e-4


def per_call(fn, number: int) -> float:
    t0 = time.process_time()
    for _ in range(number):
        fn()
    return (time.process_time() - t0) / number * 1e6


def cases(n: int, number: int):
    rng = np.random.default_rng(n)
    spec = ModelSpec(n=n)
    x0 = 1e-3 * rng.standard_normal(2 * n)
    t = time.perf_counter()
    plant = LinearPlant(spec, DT, x0)
    plant.prepare_switch_grid(H)
    build = time.perf_counter() - t
    core = SimulatorCore(LinearPlant(spec, DT, x0), dt_ns=10_000_000, mode="realtime", timeout=1.0,
                         total_steps=None, kick_segment=n, kick_amplitude=0.0, w_max=1e9, actuator_period=H)
    u = 1e-3 * rng.standard_normal(n)
    arrivals = rng.uniform(0.0, DT, size=(64, n))
    S = np.array([[core.switch_of(a) for a in row] for row in arrivals])
    assert all(plant._grid_index(s) is not None for s in S)
    it = iter(range(10 ** 12))

    def reset():
        if plant.x[0] > 1.0 or plant.x[0] < -1.0:
            plant.x = x0.copy()

    def plain():
        plant.step(u)
        reset()

    def table():
        plant.step(u, switch=S[next(it) % 64])
        reset()

    def cut():
        plant.x = plant._cut(u, S[next(it) % 64])
        plant.u_held = u
        reset()

    def bookkeeping():
        core._arrival = dict(zip(range(1, n + 1), arrivals[next(it) % 64].tolist()))
        core._switch_times(set(), False)
        if len(core.rec_switch) > 10000:
            core.rec_switch.clear()
            core.rec_arrival.clear()
    for s in S:                    # warm the cut method's cache of piece lengths
        plant._cut(u, s)
    return build, {"plain step": plain, "table step": table, "cut step": cut, "core bookkeeping": bookkeeping}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--number", type=int, default=2000)
    ap.add_argument("--n", type=int, nargs="+", default=[10, 40])
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    res = {"loadavg_before": os.getloadavg(), "dt_s": DT, "actuator_period_s": H, "n": {}}
    for n in a.n:
        build, fns = cases(n, a.number)
        t = {k: [] for k in fns}
        for _ in range(a.reps):
            for k, fn in fns.items():
                t[k].append(per_call(fn, a.number))
        med = {k: statistics.median(v) for k, v in t.items()}
        res["n"][str(n)] = {"table_build_s": build, "us_per_step_median": med,
                            "table_over_plain": med["table step"] / med["plain step"],
                            "cut_over_table": med["cut step"] / med["table step"]}
        print(f"N={n}: table built in {build:.3f} s; us/step (median of {a.reps}): "
              + ", ".join(f"{k} {v:.1f}" for k, v in med.items())
              + f"; table/plain {med['table step'] / med['plain step']:.2f}, cut/table "
              f"{med['cut step'] / med['table step']:.1f}")
    res["loadavg_after"] = os.getloadavg()
    print(f"load average before {res['loadavg_before']}, after {res['loadavg_after']}")
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
