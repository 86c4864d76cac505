"""Two studies behind docs/FAULT_TOLERANCE.md, one JSON line per N on stdout.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/bench/fault_tolerance_study.py sweep 5,7,8,12,16,25,35
    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/bench/fault_tolerance_study.py compare 4,6,10,20,40

``sweep``: the fault-tolerant design at more N (100 Hz): the worst required scenario with and
without the fallback rows, nominal and post-failure tip settling, CPU time. ``compare``: one
robust K without fallback rows (``synthesis.fault_tolerant.robust_single_k``) against it.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from common.cli_errors import ArgumentParser, run_main  # noqa: E402


def sweep(n: int) -> dict:
    from sim.params import ModelSpec
    from sim.simulate import simulate
    from synthesis.design import design
    from synthesis.evaluation import fault_tolerance
    spec = ModelSpec(n=n)
    c = time.process_time()
    res, _ = design(spec, "fault_tolerant")
    ft = fault_tolerance(spec, res.K, res.fallback, responses=True)
    K0 = design(spec, "settle")[0].K
    return {"n": n, "cpu_s": time.process_time() - c, "worst": ft["worst_required"], "ok": ft["required_ok"],
            "settle": simulate(spec, res.K).settling_time(), "settle_ref": simulate(spec, K0).settling_time(),
            "worst_post": ft["worst_tip_settling"], "before": ft["worst_required_no_reconfig"]}


def compare(n: int) -> dict:
    from sim.params import ModelSpec
    from sim.simulate import simulate
    from synthesis.design import design
    from synthesis.evaluation import fault_tolerance
    from synthesis.fault_tolerant import robust_single_k
    spec = ModelSpec(n=n)
    K0 = design(spec, "settle")[0].K
    t = time.perf_counter()
    K, info = robust_single_k(spec, 0.01, k_max=10.0, K0=K0)
    ft = fault_tolerance(spec, K, None)
    return {"n": n, "wall_s": time.perf_counter() - t, "worst": ft["worst_required"], "ok": ft["required_ok"],
            "nominal_settling_s": simulate(spec, K, dt=0.01).settling_time(),
            "worst_post_failure_settling": ft["worst_tip_settling"], "rounds": info["rounds"],
            "max_abs_u_nominal": ft["scenarios"][0]["max_abs_u"]}


def _main(argv) -> int:
    ap = ArgumentParser(prog="fault_tolerance_study.py", description=__doc__.splitlines()[0])
    ap.add_argument("study", choices=("sweep", "compare"))
    ap.add_argument("ns", help="comma-separated N, e.g. 4,6,10")
    args = ap.parse_args(argv)
    try:
        ns = [int(v) for v in args.ns.split(",")]
    except ValueError:
        ap.error(f"ns={args.ns!r}: must be comma-separated integers")
    for n in ns:
        print(json.dumps((sweep if args.study == "sweep" else compare)(n)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(_main))
