"""Time the fault-tolerant design (method ``fault_tolerant``) over N; cost-vs-N table.

For each N: the design through ``synthesis.design.design`` (the CLI's defaults: k_max 10, E range
0.5..2, seed 0), wall and CPU time, the worst required scenario with the fallback rows in force
and without reconfiguration, the nominal tip settling; every figure recomputed from the final
matrices. Results are appended to the JSON-lines output as each design finishes.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/bench/fault_tolerant.py --n 10,20,40,80,160 \\
        --rate 100 --out scripts/bench/results/fault_tolerant.jsonl

``--case N:RATE:DAMPING`` adds a design at a given rate (Hz) and Kelvin-Voigt damping (s).
"""

from __future__ import annotations

import argparse
import json
import os
import time

from common.blas import blas_threads


def one(n, rate, tau):
    from sim.params import ModelSpec
    from synthesis.design import design
    from synthesis.evaluation import fault_tolerance
    from sim.simulate import simulate
    spec = ModelSpec(n=n, damping=tau, damping_model="kelvin_voigt")
    w0, c0 = time.perf_counter(), time.process_time()
    res, _ = design(spec, "fault_tolerant", rate_hz=rate)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    ft = fault_tolerance(spec, res.K, res.fallback, rate_hz=rate, responses=False)
    ts = simulate(spec, res.K, dt=1.0 / rate).settling_time()
    return {"n": n, "rate_hz": rate, "damping": tau, "wall_s": wall, "cpu_s": cpu,
            "settle_step_wall_s": res.options.get("settle_design_wall_time_s"),
            "worst_rho": ft["worst_required"]["rho"], "worst_scenario": ft["worst_required"]["name"],
            "worst_rho_no_reconfig": ft["worst_required_no_reconfig"]["rho"],
            "worst_scenario_no_reconfig": ft["worst_required_no_reconfig"]["name"],
            "required_ok": ft["required_ok"], "tip_settling_s": ts,
            "steps": [s["step"] for s in res.options["fault_tolerant"]["steps"]],
            "load_average_1min": os.getloadavg()[0]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", default="10,20,40,80,160")
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--damping", type=float, default=0.0)
    ap.add_argument("--case", action="append", default=[], help="N:RATE:DAMPING")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    cases = [(int(n), a.rate, a.damping) for n in a.n.split(",") if n]
    cases += [(int(c.split(":")[0]), float(c.split(":")[1]), float(c.split(":")[2])) for c in a.case]
    with blas_threads(1):
        for n, rate, tau in cases:
            r = one(n, rate, tau)
            with open(a.out, "a") as f:
                f.write(json.dumps(r) + "\n")
            print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
