#!/usr/bin/env python3
"""Command latency in real time beside the latency each design holds (``synthesis.latency``).

    .venv/bin/python scripts/bench/command_latency.py [--runs 3] [--duration 10] [--n 10 40] \\
        [--out scripts/bench/results/command_latency.jsonl]

Per N: the tolerated uniform command latency of the design at its rate (nominal loop; the shipped
``config/gains_nN`` where there is one, else ``python -m synthesis --n N`` made once), then
``--runs`` real-time runs of ``--duration`` s of sim time (one process per segment, no bag), each
under the machine-wide graph lock (``flock /tmp/softarm-ros.lock``), with from its
``summary.json`` the command latency median and p99 (arrival after the tick), the share of the
commands taken that arrived later than the tolerated latency, ``rel_dev_offline`` (the run's plant
under its commands and switch times), ``rel_dev_ideal`` (against the zero-latency loop), late
periods, overruns and steps/s, and the load average before the run. One JSON line per run,
appended as it ends.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
LOCK = "/tmp/softarm-ros.lock"
KEYS = ("command_latency_ms_median", "command_latency_ms_p99", "rel_dev_offline", "rel_dev_ideal", "late_periods",
        "overruns", "steps", "steps_per_s", "status")


def gain_dir(n: int, work: Path) -> Path:
    shipped = ROOT / "ros2_ws" / "src" / "soft_arm" / "config" / f"gains_n{n}"
    if (shipped / "K.npz").exists():
        return shipped
    out = work / f"gains_n{n}"
    if not (out / "K.npz").exists():
        subprocess.run([sys.executable, "-m", "synthesis", "--n", str(n), "--out", str(out), "--no-figures",
                        "--quiet"], cwd=ROOT, check=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--n", type=int, nargs="+", default=[10, 40])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "softarm-bench-latency")
    a = ap.parse_args()
    from synthesis.check import gain_dir_model
    from synthesis.latency import design_latency
    a.work.mkdir(parents=True, exist_ok=True)
    for n in a.n:
        g = gain_dir(n, a.work)
        spec, gs = gain_dir_model(g)
        tol = design_latency(spec, gs.K, gs.rate_hz)
        print(f"N={n} {g}: nominal loop at {gs.rate_hz:g} Hz stable up to a uniform command latency of "
              f"{tol['tau_max_s'] * 1e3:.2f} ms (holds the period: {tol['holds_period']})", flush=True)
        for r in range(a.runs):
            out = a.work / f"run_n{n}_{r}"
            load = os.getloadavg()
            p = subprocess.run(["flock", LOCK, sys.executable, str(ROOT / "scripts" / "spawn.py"), "--n", str(n),
                                "--gains", str(g), "--mode", "realtime", "--duration", str(a.duration), "--out",
                                str(out), "--overwrite", "--no-bag", "--no-plot", "--quiet"], cwd=ROOT,
                               capture_output=True, text=True)
            try:
                s = json.loads((out / "summary.json").read_text())
                z = np.load(out / "run.npz")
            except (OSError, ValueError):
                print(f"  run {r}: no summary (exit {p.returncode}): {p.stderr.strip()[-300:]}", flush=True)
                continue
            arr = z["arrival"][np.isfinite(z["arrival"])]
            rec = {"n": n, "run": r, "gains": str(g), "rate_hz": gs.rate_hz, "loadavg": load, "exit": p.returncode,
                   "tolerated_latency_ms": tol["tau_max_s"] * 1e3, "holds_period": tol["holds_period"],
                   "share_later_than_tolerated": float(np.mean(arr > tol["tau_max_s"])) if arr.size else None,
                   **{k: s.get(k) for k in KEYS}}
            print("  " + json.dumps(rec), flush=True)
            if a.out:
                with open(a.out, "a") as f:
                    f.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
