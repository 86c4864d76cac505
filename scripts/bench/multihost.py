#!/usr/bin/env python3
"""Benchmark: N = 40 on one host (the recorder in its own process, both layouts) and across 2 and 4
namespace hosts (steps/s, first step, late fraction in real time).

    sudo nohup .venv/bin/python scripts/bench/multihost.py --out scripts/bench/results/multihost.json > scripts/bench/results/multihost.log 2>&1 &

One-host runs go inside one namespace made here (``sa-XXXX-one``), the multi-host ones through
``scripts/netns_hosts.py``; every namespace is removed afterwards. Gains: the shipped N = 40 set
(100 Hz). Each result is appended to ``--out`` as it comes (a JSON list).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from spawner.netns import NetnsHosts  # noqa: E402

GAINS = ROOT / "ros2_ws" / "src" / "soft_arm" / "config" / "gains_n40"


def _row(name, s, wall):
    late = s.get("late_periods", 0)
    steps = s.get("steps") or 0
    return {"case": name, "mode": s.get("mode"), "layout": s.get("layout"), "steps": steps,
            "steps_per_s": s.get("steps_per_s"), "first_step_s": s.get("time_to_first_step_s"),
            "late_fraction": (late / steps) if steps else None, "status": s.get("status"),
            "recorder_gaps": s.get("recorder_gaps"), "bag_messages": s.get("bag_messages"), "wall_s": wall}


def one_host(tmp, mode, layout, duration, domain):
    out = tmp / f"one-{mode}-{layout}"
    with NetnsHosts([("one", "10.213.90.1")]) as hosts:
        argv = [sys.executable, str(ROOT / "scripts" / "spawn.py"), "--n", "40", "--gains", str(GAINS),
                "--mode", mode, "--layout", layout, "--duration", str(duration), "--domain-id", str(domain),
                "--out", str(out), "--no-plot", "--quiet"]
        t0 = time.time()
        subprocess.run(hosts.exec_argv("one", argv), cwd=ROOT, capture_output=True, timeout=900)
        wall = time.time() - t0
    return json.loads((out / "summary.json").read_text()), wall


def multi_host(tmp, k, mode, duration, domain):
    from spawner.netns import run_plan
    import yaml
    per = 40 // k
    hosts = {"h0": {"address": f"10.213.{91 + k}.1", "simulator": True, "recorder": True, "segments": f"1-{per}"}}
    for i in range(1, k):
        hosts[f"h{i}"] = {"address": f"10.213.{91 + k}.{i + 1}", "segments": f"{i * per + 1}-{(i + 1) * per}"}
    plan = tmp / f"plan{k}-{mode}.yaml"
    plan.write_text(yaml.safe_dump({"n": 40, "hosts": hosts, "mode": mode, "duration": duration,
                                    "domain_id": domain, "gains": str(GAINS)}, sort_keys=False))
    out = tmp / f"multi{k}-{mode}"
    t0 = time.time()
    r = run_plan(plan, out, spawn_args=["--no-plot", "--quiet"], timeout=900)
    wall = time.time() - t0
    s = json.loads((out / "h0" / "summary.json").read_text())
    s["bytes"] = r["bytes"]
    return s, wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--cases", default="one,multi", help="one, multi or both (comma-separated)")
    args = ap.parse_args(argv)
    from spawner.netns import sigterm_as_interrupt
    sigterm_as_interrupt()
    res = []
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def save(row):
        res.append(row)
        out.write_text(json.dumps(res, indent=1))
        print(json.dumps(row), flush=True)
    with tempfile.TemporaryDirectory(prefix="softarm-bench-mh-") as tmp:
        tmp = Path(tmp)
        if "one" in args.cases:
            for layout in ("process-per-segment", "one-process"):
                s, wall = one_host(tmp, "lockstep", layout, args.duration, 80)
                save(_row("1 host, recorder process", s, wall))
        if "multi" in args.cases:
            for mode in ("lockstep", "realtime"):
                if mode == "realtime":
                    s, wall = one_host(tmp, mode, "process-per-segment", args.duration, 81)
                    save(_row("1 host", s, wall))
                for k in (2, 4):
                    s, wall = multi_host(tmp, k, mode, args.duration, 82 + k)
                    row = _row(f"{k} hosts", s, wall)
                    row["link_bytes"] = s["bytes"]
                    save(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
