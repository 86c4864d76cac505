#!/usr/bin/env python3
"""Benchmark: real time at N = 10 across three namespace hosts, one rate after another.

    sudo nohup .venv/bin/python scripts/bench/multihost_realtime.py 50 25 20 > scripts/bench/results/multihost_rt.log 2>&1 &

Hosts as ``tests/test_graph_multihost_realtime.py``: ``sim`` (simulator, recorder), ``a``
(segments 1-5), ``b`` (6-10), shared memory off, 20 s of wall clock per rate, hand-made stable
gains written for each rate (``spawner.harness.gains_for``). One JSON line per rate: late
periods, step latency (sensors out -> step resolved), the load average before and after.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    import numpy as np
    import yaml
    from spawner.harness import gains_for
    from spawner.netns import run_plan
    from sim.params import ModelSpec
    rates = [float(x) for x in (sys.argv[1:] if argv is None else argv)] or [50.0]
    spec = ModelSpec(n=10)
    for rate in rates:
        g = gains_for(10, Path(tempfile.gettempdir()) / f"softarm-test-gains-{os.getuid()}"
                      / f"handmade_n10_{rate:g}hz_{spec.hash[7:19]}", rate_hz=rate)
        d = {"n": 10, "hosts": {"sim": {"address": "10.213.85.1", "simulator": True, "recorder": True},
                                "a": {"address": "10.213.85.2", "segments": "1-5"},
                                "b": {"address": "10.213.85.3", "segments": "6-10"}},
             "mode": "realtime", "rate": rate, "duration": 20.0, "domain_id": 85, "gains": str(g)}
        tmp = Path(tempfile.mkdtemp(prefix="softarm-bench-rt-"))
        (tmp / "plan.yaml").write_text(yaml.safe_dump(d))
        l0 = os.getloadavg()[0]
        r = run_plan(tmp / "plan.yaml", tmp / "run", order=["a", "b", "sim"], spawn_args=["--skip-check", "--no-plot"])
        l1 = os.getloadavg()[0]
        z = np.load(tmp / "run" / "sim" / "run.npz")
        steps = int(z["u"].shape[0])
        late = int(np.count_nonzero(z["late"] + z["missing"]))
        lat = z["res_wall"][:steps] - z["pub_wall"][:steps]
        print(json.dumps({"rate_hz": rate, "status": r["status"], "late_periods": late, "steps": steps,
                          "late_fraction": late / steps if steps else None,
                          "step_latency_ms_p50": float(np.median(lat) * 1e3),
                          "step_latency_ms_p99": float(np.percentile(lat, 99) * 1e3),
                          "load_before": l0, "load_after": l1, "out": str(tmp)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
