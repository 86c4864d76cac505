#!/usr/bin/env python3
"""Benchmark: the cost of TLS links (plan ``security: tls``) for the three-host N = 10 plan, side by side.

    sudo nohup .venv/bin/python scripts/bench/tls.py --out scripts/bench/results/tls.json --repeats 3 > scripts/bench/results/tls.log 2>&1 &

Hosts ``sim`` (simulator, recorder), ``a`` (segments 1-5), ``b`` (segments 6-10) as network
namespaces (``scripts/netns_hosts.py``). Per repeat, interleaved: lockstep without and with TLS
(steps/s, wall time to the first step), then real time at the gains' 100 Hz without and with TLS
(late fraction, ``--realtime-rate``, default 20 Hz). Gains: the tests' hand-made stabilising N = 10 sets
(``spawner.harness.gains_for``). Each row is appended to ``--out`` as it comes, with
``/proc/loadavg`` before the run; the summary prints medians and with/without ratios.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import spawner  # noqa: E402,F401



def _gains(rate_hz: float) -> Path:
    import os
    from spawner.harness import gains_for
    from sim.params import ModelSpec
    return gains_for(10, Path(tempfile.gettempdir()) / f"softarm-test-gains-{os.getuid()}"
                     / f"handmade_n10_{rate_hz:g}hz_{ModelSpec(n=10).hash[7:19]}", rate_hz=rate_hz)


def _plan(tmp: Path, security: str, mode: str, duration: float, domain: int, certs: Path, digest: str,
          rate_hz: float = 100.0) -> Path:
    import yaml
    d = {"n": 10, "hosts": {"sim": {"address": "10.213.77.1", "simulator": True, "recorder": True},
                            "a": {"address": "10.213.77.2", "segments": "1-5"},
                            "b": {"address": "10.213.77.3", "segments": "6-10"}},
         "mode": mode, "duration": duration, "domain_id": domain, "gains": str(_gains(rate_hz)),
         "security": security, "certs": str(certs), "ca_sha256": digest}
    f = tmp / f"plan-{security}-{mode}.yaml"
    f.write_text(yaml.safe_dump(d, sort_keys=False))
    return f


def run_case(tmp: Path, k: int, security: str, mode: str, duration: float, certs: Path, digest: str,
             rate_hz: float) -> dict:
    from spawner.netns import run_plan
    plan = _plan(tmp, security, mode, duration, 77, certs, digest, rate_hz)
    out = tmp / f"run-{k}-{security}-{mode}"
    load = Path("/proc/loadavg").read_text().split()[:3]
    t0 = time.time()
    r = run_plan(plan, out, order=["a", "b", "sim"], spawn_args=["--no-plot", "--quiet", "--skip-check"],
                 timeout=900)
    wall = time.time() - t0
    try:
        s = json.loads((out / "sim" / "summary.json").read_text())
    except (OSError, ValueError):
        s = {}
    try:
        import numpy as np
        steps = int(np.load(out / "sim" / "run.npz")["u"].shape[0])
    except (OSError, ValueError, KeyError):
        steps = 0
    return {"repeat": k, "security": security, "mode": mode, "rate_hz": rate_hz, "status": s.get("status"),
            "exit": r["status"],
            "steps": steps, "steps_per_s": s.get("steps_per_s"), "first_step_s": s.get("time_to_first_step_s"),
            "step_latency_ms_median": s.get("step_latency_ms_median"),
            "late_fraction": (s.get("late_periods", 0) / steps) if steps else None,
            "missing_commands": s.get("missing_commands"), "wall_s": wall, "loadavg": load,
            "link_bytes_sim": r["bytes"].get("sim")}


def _median(rows, key):
    v = [r[key] for r in rows if r.get(key) is not None]
    return statistics.median(v) if v else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lockstep-duration", type=float, default=10.0, help="sim s of each lockstep run")
    ap.add_argument("--realtime-duration", type=float, default=10.0, help="sim s of each real-time run")
    ap.add_argument("--modes", default="lockstep,realtime")
    ap.add_argument("--realtime-rate", type=float, default=20.0,
                    help="control rate of the real-time runs, Hz (20: what three hosts on 2 cores hold; "
                         "BENCHMARKS.md, 'Real time at N = 10 across three hosts')")
    args = ap.parse_args(argv)
    from spawner.netns import sigterm_as_interrupt
    sigterm_as_interrupt()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    from spawner.plan import read_plan
    from spawner.tls import make_certs
    with tempfile.TemporaryDirectory(prefix="softarm-bench-tls-") as tmp:
        tmp = Path(tmp)
        certs = tmp / "certs"
        digest = make_certs(read_plan(_plan(tmp, "none", "lockstep", 1.0, 77, certs, "0" * 64)), certs)
        for k in range(args.repeats):
            for mode in args.modes.split(","):
                dur = args.lockstep_duration if mode == "lockstep" else args.realtime_duration
                # Interleaved, alternating which goes first, so drifting load hits both alike.
                for security in (("none", "tls") if k % 2 == 0 else ("tls", "none")):
                    rate = 100.0 if mode == "lockstep" else args.realtime_rate
                    row = run_case(tmp, k, security, mode, dur, certs, digest, rate)
                    rows.append(row)
                    out.write_text(json.dumps(rows, indent=1))
                    print(json.dumps(row), flush=True)
    summary = {}
    for mode in args.modes.split(","):
        for key in ("steps_per_s", "first_step_s", "step_latency_ms_median", "late_fraction"):
            a = _median([r for r in rows if r["mode"] == mode and r["security"] == "none"], key)
            b = _median([r for r in rows if r["mode"] == mode and r["security"] == "tls"], key)
            summary[f"{mode} {key}"] = {"none": a, "tls": b, "tls/none": (b / a) if a and b is not None else None}
    print(json.dumps({"medians": summary}, indent=1), flush=True)
    out.write_text(json.dumps({"rows": rows, "medians": summary}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
