#!/usr/bin/env python3
"""Real time side by side: this tree against another checkout (e.g. commit 738353c), interleaved.

    git worktree add --detach /tmp/rt-base 738353c
    nice -n 5 .venv/bin/python scripts/bench/realtime.py --base /tmp/rt-base --runs 3 --duration 30 \\
        --out scripts/bench/results/realtime.json                      # one JSON line per run, appended as it ends
    .venv/bin/python scripts/bench/realtime.py --report scripts/bench/results/realtime.json   # the BENCHMARKS.md table

Each run spawns N segments (one process each) and the simulator at the gains' rate (100 Hz) in
real time, with the bag (unless ``--no-bag``), under the machine-wide graph lock
(``flock /tmp/softarm-ros.lock``), alternating the two trees run by run so that both see the same
load. Both run with this interpreter (same rclpy); each tree's spawner puts its own sources
first on the nodes' PYTHONPATH. Recorded per run: the load average before it, and from
``summary.json`` steps/s, late periods, overruns, late neighbour steps, late / missing commands,
segments declared dead, mode switches and (this tree) CPU per step per process.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
LOCK = "/tmp/softarm-ros.lock"
KEYS = ("steps", "steps_per_s", "late_periods", "overruns", "late_neighbour_steps", "late_commands",
        "missing_commands", "segments_declared_dead", "mode_switches", "cpu_ms_per_step", "recorder_gaps", "status")


def gains(n: int, work: Path) -> Path:
    """The fault-tolerant design for N at 100 Hz (``python -m synthesis``), made once."""
    out = work / f"gains_n{n}"
    if not (out / "K.npz").exists():
        subprocess.run([sys.executable, "-m", "synthesis", "--n", str(n), "--out", str(out), "--no-figures",
                        "--quiet"], cwd=ROOT, check=True)
    return out


def run_one(tree: Path, n: int, duration: float, g: Path, work: Path, domain: int, bag: bool,
            lock: bool = True) -> dict:
    out = work / f"run_{tree.name}_{time.time_ns()}"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = os.pathsep.join([str(tree / "ros2_ws/src/soft_arm"), str(tree)])
    argv = (["flock", LOCK] if lock else []) + [
        sys.executable, str(tree / "scripts/spawn.py"), "--n", str(n), "--gains", str(g),
        "--mode", "realtime", "--duration", str(duration), "--domain-id", str(domain), "--out", str(out),
        "--no-plot", "--quiet"] + ([] if bag else ["--no-bag"])
    t0 = time.time()
    p = subprocess.run(argv, cwd=tree, env=env, capture_output=True, text=True)
    load = os.getloadavg()    # just after the lock was taken would be better; the run's end is next best
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        s = {}
    r = {"tree": str(tree), "n": n, "duration": duration, "bag": bag,
         "rc": p.returncode,
         "wall_s": time.time() - t0, "loadavg_after": load, **{k: s.get(k) for k in KEYS}}
    if p.returncode != 0:
        r["stderr"] = p.stderr[-600:]
    return r


def report(path: Path) -> str:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    lines = ["| tree | N | bag | runs | steps/s | late % | overruns % | late neighbour steps | missing | dead (runs) "
             "| mode switches | CPU/step sim, seg median, rec (ms) | load (1 min) |", "|" + "---|" * 13]
    groups = {}
    for r in rows:
        groups.setdefault((r["tree"], r["n"], r["bag"]), []).append(r)
    for (tree, n, bag), rs in groups.items():
        def med(key, f=None):
            vals = [f(r) if f is not None else r.get(key) for r in rs if r.get(key) is not None]
            vals = [v for v in vals if v is not None]
            return float(np.median(vals)) if vals else float("nan")
        late = med("late_periods", lambda r: 100.0 * r["late_periods"] / r["steps"] if r.get("steps") else None)
        over = med("overruns", lambda r: 100.0 * r["overruns"] / r["steps"] if r.get("steps") else None)
        cpu = [r.get("cpu_ms_per_step") for r in rs if r.get("cpu_ms_per_step")]
        cpu_txt = ("n/a" if not cpu else ", ".join(
            f"{np.median([c[k] for c in cpu if c.get(k) is not None]):.2f}" if any(c.get(k) is not None for c in cpu)
            else "n/a" for k in ("simulator", "segments_median", "recorder")))
        dead = sum(1 for r in rs if r.get("segments_declared_dead"))
        lines.append(f"| {Path(tree).name} | {n} | {'on' if bag else 'off'} | {len(rs)} | {med('steps_per_s'):.1f} | "
                     f"{late:.2f} | {over:.2f} | {med('late_neighbour_steps'):.0f} | {med('missing_commands'):.0f} | "
                     f"{dead} | {med('mode_switches'):.0f} | {cpu_txt} | "
                     f"{np.median([r['loadavg_after'][0] for r in rs]):.1f} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, help="the other checkout (e.g. a worktree at 738353c)")
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--gains", type=Path, default=None, help="gain directory (default: designed once for --n)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--no-bag", action="store_true")
    ap.add_argument("--domain-id", type=int, default=30)
    ap.add_argument("--out", type=Path, default=ROOT / "scripts" / "bench" / "results" / "realtime.json")
    ap.add_argument("--report", type=Path, default=None)
    ap.add_argument("--no-lock", action="store_true",
                    help="do not take the graph lock per run (the whole benchmark already runs under it)")
    a = ap.parse_args()
    if a.report is not None:
        print(report(a.report))
        return 0
    work = Path(tempfile.mkdtemp(prefix="bench-realtime-"))
    g = a.gains.resolve() if a.gains else gains(a.n, work)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    trees = [ROOT] + ([a.base.resolve()] if a.base else [])
    for i in range(a.runs):
        for tree in (trees if i % 2 == 0 else trees[::-1]):
            r = run_one(tree, a.n, a.duration, g, work, a.domain_id, not a.no_bag, lock=not a.no_lock)
            print(json.dumps(r), flush=True)
            with open(a.out, "a") as f:
                f.write(json.dumps(r) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
