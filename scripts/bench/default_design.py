#!/usr/bin/env python
"""Benchmark of the default design: ``python -m synthesis --n N --out DIR`` for 4 <= N <= 80.

Target: within 2 minutes, stable at 100 Hz. Each N is run as the user runs
it (a fresh process, defaults only); wall time and CPU time (user + system of the child) are
recorded, median of ``--repeats`` runs, with the design's spectral radius and settling time.
Results are appended to ``scripts/bench/results/default_design.json`` after every run (a rerun resumes)
and the table of BENCHMARKS.md, "Default design", is rewritten between its ``default-design`` markers.

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/bench/default_design.py &
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from common.atomic import atomic_file
from common.blas import one_thread_env

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "scripts" / "bench" / "results" / "default_design.json"
MD = ROOT / "BENCHMARKS.md"
MARKERS = ("<!-- default-design:start -->\n", "<!-- default-design:end -->")
COMMAND = "OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/bench/default_design.py &"


def one(n):
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "g"
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "synthesis", "--n", str(n), "--out", str(out), "--quiet"],
                           cwd=ROOT, capture_output=True, text=True, env=dict(os.environ, **one_thread_env()))
        wall = time.perf_counter() - t
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        row = {"n": n, "wall_s": wall, "cpu_s": cpu, "exit": p.returncode, "stderr": p.stderr.strip()[-300:]}
        if p.returncode == 0:
            rep = json.loads((out / "report.json").read_text())
            row.update({k: rep[k] for k in ("spectral_radius_zoh", "tip_settling_s", "max_abs_u", "gamma_certified",
                                            "gamma_paper_plant", "iterations")})
            row["stopped_by_time_limit"] = rep["options"].get("stopped_by_time_limit")
        return row


def render(rows):
    lines = ["`python -m synthesis --n N --out DIR` with defaults (method `settle`, k_max 10, 100 Hz), "
             "each run a fresh process. Target: < 120 s wall time and stable at 100 Hz for 4 <= N <= 80. "
             "Wall time depends on what else runs on the machine (2 cores, shared); CPU time less so.", "",
             f"Command: `{COMMAND}`; machine: {platform.machine()}, {os.cpu_count()} cores, "
             f"Python {platform.python_version()}. Load average at the last run: {os.getloadavg()[0]:.1f}.", "",
             "| N | runs | wall s (median) | CPU s (median) | exit | rho ZOH 100 Hz | settling s | max abs u "
             "| time limit hit |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for n in sorted({r["n"] for r in rows}):
        rs = [r for r in rows if r["n"] == n]
        last = rs[-1]
        rho = f"{last['spectral_radius_zoh']:.6f}" if "spectral_radius_zoh" in last else "-"
        st = f"{last['tip_settling_s']:.2f}" if "tip_settling_s" in last else "-"
        mu = f"{last['max_abs_u']:.1f}" if "max_abs_u" in last else "-"
        lines.append(f"| {n} | {len(rs)} | {statistics.median(r['wall_s'] for r in rs):.1f} | "
                     f"{statistics.median(r['cpu_s'] for r in rs):.1f} | {last['exit']} | {rho} | {st} | {mu} | "
                     f"{last.get('stopped_by_time_limit')} |")
    text = MD.read_text()
    start, end = text.index(MARKERS[0]) + len(MARKERS[0]), text.index(MARKERS[1])
    text = text[:start] + "\n".join(lines) + "\n" + text[end:]
    atomic_file(MD, lambda f: f.write(text.encode()))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--ns", default="4,10,20,40,60,80")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    rows = json.loads(DATA.read_text()) if DATA.exists() else []
    for n in [int(x) for x in args.ns.split(",")]:
        while sum(r["n"] == n for r in rows) < args.repeats:
            row = one(n)
            rows.append(row)
            atomic_file(DATA, lambda f: f.write(json.dumps(rows, indent=1).encode()))
            render(rows)
            print(json.dumps({k: v for k, v in row.items() if k != "stderr"}), flush=True)
    render(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
