"""The fault-tolerant design at more N (100 Hz): worst required scenario before/after, settling.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/fault_tolerance_sweep.py 5,7,8,12,16,25,35
"""
import sys
import json
import time
from sim.params import ModelSpec
from synthesis.api import design, fault_tolerance
from sim.simulate import simulate
for n in map(int, sys.argv[1].split(",")):
    spec = ModelSpec(n=n)
    c = time.process_time()
    res, _ = design(spec, "fault_tolerant")
    ft = fault_tolerance(spec, res.K, res.fallback, responses=True)
    K0 = design(spec, "settle")[0].K
    print(json.dumps({"n": n, "cpu_s": time.process_time() - c, "worst": ft["worst_required"], "ok": ft["required_ok"],
        "settle": simulate(spec, res.K).settling_time(), "settle_ref": simulate(spec, K0).settling_time(),
        "worst_post": ft["worst_tip_settling"], "before": ft["worst_required_no_reconfig"]}), flush=True)
