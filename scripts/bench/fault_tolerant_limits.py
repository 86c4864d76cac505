"""Where a fault-tolerant design exists: the smallest rate and the smallest Kelvin-Voigt damping.

For each N, the fault-tolerant method (``synthesis.fault_tolerant``) is run at damping 0 for the
rates 100, 200, 400, 800 Hz (ascending, stopping at the first that meets every required scenario
at spectral radius <= 0.999), and at 100 Hz for the Kelvin-Voigt damping 0, 1e-4, 1e-3, 1e-2 s
(ascending, likewise). Every figure is recomputed from the final matrices. One JSON line per
design is appended to the output as it finishes.

    OPENBLAS_NUM_THREADS=1 nohup .venv/bin/python scripts/bench/fault_tolerant_limits.py \
        --out scripts/bench/results/fault_tolerant_limits.jsonl &
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

# The repository first: this directory's synthesis.py (the synthesis benchmark) would shadow the package.
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from common.blas import blas_threads

RATES = (100.0, 200.0, 400.0, 800.0)
DAMPINGS = (0.0, 1e-4, 1e-3, 1e-2)
NS = (4, 6, 10, 20, 40, 60, 80, 120, 160)


def one(n, rate, tau, settle_budget):
    from sim.params import ModelSpec
    from synthesis.design import design
    from synthesis.fault_tolerant import design_fault_tolerant
    from synthesis.scenarios import TARGET_RHO, ScenarioModels, scenario_set, scenario_table
    spec = ModelSpec(n=n, damping=tau, damping_model="kelvin_voigt")
    t0 = time.perf_counter()
    K0 = design(spec, "settle", k_max=10.0, rate_hz=rate, max_seconds=settle_budget or None)[0].K
    K, fb, info = design_fault_tolerant(spec, 1.0 / rate, k_max=10.0, K0=K0)
    wall = time.perf_counter() - t0
    tab = scenario_table(ScenarioModels(spec, 1.0 / rate), K, fb, scenario_set(n), responses=False)
    worst = max(tab, key=lambda r: r["rho"])
    worst0 = max(tab, key=lambda r: r["rho_no_reconfig"])
    return {"n": n, "rate_hz": rate, "damping": tau, "feasible": worst["rho"] <= TARGET_RHO,
            "worst_rho": worst["rho"], "worst_scenario": worst["name"],
            "worst_rho_no_reconfig": worst0["rho_no_reconfig"], "worst_scenario_no_reconfig": worst0["name"],
            "design_wall_time_s": wall, "settle_budget_s": settle_budget}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", default=",".join(map(str, NS)))
    a = ap.parse_args()
    with blas_threads(1):
        for n in (int(v) for v in a.n.split(",")):
            budget = 300.0 if n >= 120 else None
            for axis, values in (("rate", RATES), ("damping", DAMPINGS[1:])):
                for v in values:
                    rate, tau = (v, 0.0) if axis == "rate" else (100.0, v)
                    try:
                        r = one(n, rate, tau, budget)
                    except Exception as e:          # recorded, the grid goes on
                        r = {"n": n, "rate_hz": rate, "damping": tau, "feasible": False, "error": repr(e)}
                    r["axis"] = axis
                    r["date"] = time.strftime("%Y-%m-%d", time.gmtime())
                    with open(a.out, "a") as f:
                        f.write(json.dumps(r) + "\n")
                    print(json.dumps(r), flush=True)
                    if r["feasible"]:
                        break


if __name__ == "__main__":
    main()
