"""One robust K (no fallback rows) against the fault-tolerant design: worst required scenario,
nominal and post-failure settling (docs/FAULT_TOLERANCE.md).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/fault_tolerance_compare.py 4,6,10,20,40
"""
import sys
import time
import json
from sim.params import ModelSpec
from sim.simulate import simulate
from synthesis.fault_tolerant import robust_single_k
from synthesis.api import design, fault_tolerance
for n in map(int, sys.argv[1].split(",")):
    spec = ModelSpec(n=n)
    K0 = design(spec, "settle")[0].K
    t = time.perf_counter()
    K, info = robust_single_k(spec, 0.01, k_max=10.0, K0=K0)
    ft = fault_tolerance(spec, K, None)
    r = {"n": n, "wall_s": time.perf_counter() - t, "worst": ft["worst_required"], "ok": ft["required_ok"],
         "nominal_settling_s": simulate(spec, K, dt=0.01).settling_time(),
         "worst_post_failure_settling": ft["worst_tip_settling"], "rounds": info["rounds"],
         "max_abs_u_nominal": ft["scenarios"][0]["max_abs_u"]}
    print(json.dumps(r), flush=True)
