#!/usr/bin/env python3
"""What the bag costs a lockstep run: steps/s with the recorder against ``--no-bag``, this tree and
another checkout side by side, interleaved.

    mkdir -p /tmp/record-base && git archive c59bed9 | tar -x -C /tmp/record-base
    nice -n 5 .venv/bin/python scripts/bench/record.py --base /tmp/record-base --n 10 40 --runs 3 \\
        --duration 5 --out scripts/bench/results/record.jsonl      # one JSON line per run, appended as it ends
    .venv/bin/python scripts/bench/record.py --report scripts/bench/results/record.jsonl   # the BENCHMARKS.md table

Each run is ``scripts/spawn.py --mode lockstep`` of one tree (one process per segment, hand-made
stable gains of ``spawner.harness.gains_for``: timing does not depend on K), with the bag (the
recorder in its own process, each tree's default) or ``--no-bag``, under the machine-wide graph
lock (``flock /tmp/softarm-ros.lock``, taken per run). For every N and repeat the four runs (two
trees x bag on/off) go in an order that alternates run by run (ABCD, DCBA, ...), so a load that
rises or falls favours none. Both trees run with this interpreter (same rclpy); each tree's
spawner puts its own sources first on the nodes' PYTHONPATH. Recorded per run: the load average
just after it, and from ``summary.json`` steps/s, the recorder's gaps, the bag's message count and
the CPU per step per process. The report gives medians, the ratio of the medians bag on / bag off
per tree, and the median of the per-repeat ratios (each bag-on run over the bag-off run of the same
repeat).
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

from common.blas import one_thread_env
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
LOCK = "/tmp/softarm-ros.lock"
KEYS = ("steps", "steps_per_s", "time_to_first_step_s", "cpu_ms_per_step", "recorder_gaps", "bag_messages",
        "rel_dev_offline", "status")


def run_one(tree: Path, n: int, duration: float, gains: Path, work: Path, domain: int, bag: bool,
            lock: bool = True) -> dict:
    out = work / f"run_{tree.name}_{n}_{'bag' if bag else 'nobag'}_{time.time_ns()}"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = child_pythonpath(root=tree)
    env.update(one_thread_env())
    argv = (["flock", LOCK] if lock else []) + [
        sys.executable, str(tree / "scripts/spawn.py"), "--n", str(n), "--gains", str(gains), "--skip-check",
        "--mode", "lockstep", "--layout", "process-per-segment", "--duration", str(duration),
        "--domain-id", str(domain), "--out", str(out), "--no-plot", "--quiet"] + ([] if bag else ["--no-bag"])
    t0 = time.time()
    p = subprocess.run(argv, cwd=tree, env=env, capture_output=True, text=True)
    load = os.getloadavg()
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        s = {}
    r = {"tree": str(tree), "n": n, "duration": duration, "bag": bag, "rc": p.returncode,
         "wall_s": time.time() - t0, "loadavg_after": load, **{k: s.get(k) for k in KEYS}}
    if p.returncode != 0:
        r["stderr"] = p.stderr[-600:]
    import shutil
    shutil.rmtree(out, ignore_errors=True)
    return r


def report(path: Path) -> str:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if r.get("steps_per_s")]
    lines = ["| tree | N | runs (bag on / off) | steps/s bag on: median (runs) | steps/s `--no-bag`: median (runs) "
             "| bag on / off (of the medians) | bag on / off, per repeat (median) | recorder CPU per step (ms, median) "
             "| recorder gaps (max) | load (1 min, median) |",
             "|" + "---|" * 10]
    for tree in dict.fromkeys(r["tree"] for r in rows):
        for n in sorted({r["n"] for r in rows if r["tree"] == tree}):
            on = [r for r in rows if r["tree"] == tree and r["n"] == n and r["bag"]]
            off = [r for r in rows if r["tree"] == tree and r["n"] == n and not r["bag"]]
            if not on or not off:
                continue
            m_on = float(np.median([r["steps_per_s"] for r in on]))
            m_off = float(np.median([r["steps_per_s"] for r in off]))
            cpu = [r["cpu_ms_per_step"].get("recorder") for r in on if r.get("cpu_ms_per_step")]
            cpu = [c for c in cpu if c is not None]
            gaps = [r["recorder_gaps"] for r in on if r.get("recorder_gaps") is not None]
            cpu_txt = f"{np.median(cpu):.2f}" if cpu else "n/a"
            # The i-th run with the bag and the i-th without are of the same repeat (minutes apart at
            # most): their ratio is the least disturbed by a load that drifts over the benchmark.
            paired = [a["steps_per_s"] / b["steps_per_s"] for a, b in zip(on, off)]
            pair_txt = f"{np.median(paired):.2f} ({', '.join(f'{x:.2f}' for x in paired)})"
            sps_on = ", ".join(f"{r['steps_per_s']:.1f}" for r in on)
            sps_off = ", ".join(f"{r['steps_per_s']:.1f}" for r in off)
            load = np.median([r["loadavg_after"][0] for r in on + off])
            lines.append(f"| {Path(tree).name} | {n} | {len(on)} / {len(off)} | {m_on:.1f} ({sps_on}) | "
                         f"{m_off:.1f} ({sps_off}) | {m_on / m_off:.2f} | {pair_txt} | {cpu_txt} | "
                         f"{max(gaps) if gaps else 'n/a'} | {load:.1f} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, help="the other checkout (e.g. an export of the commit before)")
    ap.add_argument("--n", type=int, nargs="+", default=[10, 40])
    ap.add_argument("--runs", type=int, default=3, help="repeats of each (tree, bag) pair per N")
    ap.add_argument("--duration", type=float, default=5.0, help="sim time per run, s")
    ap.add_argument("--domain-id", type=int, default=31)
    ap.add_argument("--out", type=Path, default=ROOT / "scripts" / "bench" / "results" / "record.jsonl")
    ap.add_argument("--report", type=Path, default=None)
    ap.add_argument("--no-lock", action="store_true",
                    help="do not take the graph lock per run (the whole benchmark already runs under it)")
    a = ap.parse_args()
    if a.report is not None:
        print(report(a.report))
        return 0
    if a.runs < 1 or a.duration <= 0:
        print(f"error: --runs={a.runs} --duration={a.duration}: need >= 1 run and a duration > 0 s",
              file=sys.stderr)
        return 2
    from spawner.harness import gains_for
    work = Path(tempfile.mkdtemp(prefix="bench-record-"))
    gains = {n: gains_for(n, work / f"gains_n{n}") for n in a.n}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    trees = [ROOT] + ([a.base.resolve()] if a.base else [])
    combos = [(t, bag) for t in trees for bag in (True, False)]
    k = 0
    for i in range(a.runs):
        for n in a.n:
            for tree, bag in (combos if k % 2 == 0 else combos[::-1]):
                r = run_one(tree, n, a.duration, gains[n], work, a.domain_id, bag, lock=not a.no_lock)
                print(json.dumps(r), flush=True)
                with open(a.out, "a") as f:
                    f.write(json.dumps(r) + "\n")
            k += 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
