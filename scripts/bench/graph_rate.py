#!/usr/bin/env python3
"""Benchmark of the node graph; results go to a JSON file, one entry per run.

    nohup nice -n 5 .venv/bin/python scripts/bench/graph_rate.py --out scripts/bench/results/graph.json > scripts/bench/results/graph.log 2>&1 &
    .venv/bin/python scripts/bench/graph_rate.py --report scripts/bench/results/graph.json     # the BENCHMARKS.md table

Measures, by spawning real graphs with scripts/spawn.py:

* lockstep, N = 10, 20, 40, both layouts (one process per segment; all segments in one
  process): steps per second, step latency (sensor publish to last command in, median and p99),
  messages per step (published, from the bag) and deliveries per step, time from spawn to the
  first step, total RSS of the graph's processes (sampled while stepping);
* real time: the highest control rate (from a candidate list, highest first) at which N = 10 and
  N = 40 run ``--rt-duration`` s (default 60) with < 1 % late periods.

Every run is appended to the JSON as soon as it ends (a rerun skips the runs already there), so
the benchmark can be interrupted and resumed. Hand-made stable gains (spawner/harness.py)
are used: timing does not depend on the values of K.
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
sys.path.insert(0, str(ROOT))

from spawner.harness import PY, SPAWN, gains_for, node_env  # noqa: E402
from common.atomic import atomic_file  # noqa: E402
from common.errors import SoftArmError  # noqa: E402

LAYOUTS = ("process-per-segment", "one-process")


def _rss_kib(pid) -> int:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def run_one(n, layout, mode, duration, rate_hz, domain, workdir, bag=True):
    """Spawn one graph, sample RSS while it steps, return its summary plus measurements."""
    from sim.params import ModelSpec
    gdir = workdir / f"gains_n{n}_r{rate_hz:g}"
    # The stiff test gains are unstable below 100 Hz at N = 40; for other rates a light velocity
    # feedback (spectral radius <= 1.011 down to 5 Hz) keeps the numbers bounded for 60 s.
    K = None if rate_hz == 100.0 else np.hstack([np.zeros((n, n)), -0.5 * np.eye(n)])
    gains_for(n, gdir, spec=ModelSpec(n=n), rate_hz=rate_hz, K=K)
    out = workdir / f"run_{n}_{layout}_{mode}_{rate_hz:g}_{time.time_ns()}"
    argv = [PY, str(SPAWN), "--n", str(n), "--gains", str(gdir), "--skip-check", "--mode", mode, "--layout", layout,
            "--duration", str(duration), "--domain-id", str(domain), "--out", str(out), "--no-plot", "--quiet"]
    if not bag:
        argv.append("--no-bag")
    load_before = os.getloadavg()[0]
    t0 = time.time()
    p = subprocess.Popen(argv, cwd=ROOT, env=node_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rss_max = 0
    while p.poll() is None:
        time.sleep(1.0)
        if (out / "started.json").exists():
            try:
                pids = json.loads((out / "spawn.json").read_text())["pids"].values()
            except (OSError, ValueError, KeyError):
                continue
            rss_max = max(rss_max, sum(_rss_kib(q) for q in pids if q))
    stdout, stderr = p.communicate()
    res = {"n": n, "layout": layout, "mode": mode, "rate_hz": rate_hz, "duration": duration, "bag": bag,
           "rc": p.returncode, "wall_s": time.time() - t0, "rss_total_mib": rss_max / 1024.0,
           "loadavg_1min_before": load_before, "loadavg_1min_after": os.getloadavg()[0]}
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        res["error"] = stderr.strip()[-300:]
        return res
    for k in ("steps", "steps_per_s", "step_latency_ms_median", "step_latency_ms_p99", "time_to_first_step_s",
              "late_periods", "missing_periods", "late_commands", "missing_commands", "rel_dev_offline",
              "bag_messages"):
        res[k] = s.get(k)
    if s.get("steps"):
        res["late_fraction"] = s["late_periods"] / s["steps"]
        if bag and s.get("bag_messages"):
            # Published per step: sensors, states, commands, /clock, marker (bag counts them all).
            res["published_per_step"] = (s["bag_messages"] - n) / s["steps"]     # minus the N handshakes
    # Deliveries per step (subscriber callbacks): sensors N, neighbour states 2(N-1), commands N,
    # plus N state copies to the simulator's bag.
    res["deliveries_per_step"] = n + 2 * (n - 1) + n + (n if bag else 0)
    import shutil
    shutil.rmtree(out, ignore_errors=True)
    return res


def _is_results(path) -> bool:
    """Whether ``path`` is a results file of this benchmark (a JSON list of run records)."""
    runs = json.loads(Path(path).read_text())
    return isinstance(runs, list) and all(isinstance(r, dict) and "n" in r for r in runs)


def _load(path):
    """Earlier results to resume from; a file that is not one refuses the run (it is not replaced)."""
    from common.outputs import check_file_target
    check_file_target(path, _is_results, "scripts/bench/graph_rate.py")
    try:
        return json.loads(Path(path).read_text())
    except OSError:
        return []


def _save(path, runs):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_file(path, lambda f: f.write(json.dumps(runs, indent=1).encode()))


def _done(runs, **key):
    return [r for r in runs if not r.get("superseded") and all(r.get(k) == v for k, v in key.items())]


def bench(args):
    runs = _load(args.out)
    work = Path(tempfile.mkdtemp(prefix="bench-graph-"))
    dom = args.domain
    for rep in range(args.reps):
        for n in args.n:
            for layout in LAYOUTS:
                key = dict(n=n, layout=layout, mode="lockstep", rep=rep)
                if _done(runs, **key):
                    continue
                print(f"lockstep N={n} {layout} rep {rep}", flush=True)
                r = run_one(n, layout, "lockstep", args.lockstep_duration, 100.0, dom, work)
                r.update(key)
                runs.append(r)
                _save(args.out, runs)
                print(json.dumps(r), flush=True)
    for n, rates in ((10, args.rt_rates_10), (40, args.rt_rates_40)):
        for rate in rates:
            key = dict(n=n, layout="process-per-segment", mode="realtime", rate_hz=float(rate))
            prev = _done(runs, **key)
            if prev:
                r = prev[0]
            else:
                print(f"realtime N={n} {rate} Hz", flush=True)
                r = run_one(n, "process-per-segment", "realtime", args.rt_duration, float(rate), dom, work)
                r.update(key)
                runs.append(r)
                _save(args.out, runs)
                print(json.dumps(r), flush=True)
            if r.get("rc") == 0 and r.get("late_fraction", 1.0) < 0.01:
                break   # the highest passing rate of the candidates (highest first)
    return 0


def _med(rs, k):
    v = [r[k] for r in rs if r.get(k) is not None]
    return float(np.median(v)) if v else float("nan")


def report(path) -> str:
    # Runs marked "superseded" (measured before a change to the nodes) stay in the file as history
    # but are left out of the tables.
    runs = [r for r in _load(path) if not r.get("superseded")]
    lines = ["| N | layout | steps/s (median of runs) | step latency median / p99 (ms) "
             "| published / deliveries per step "
             "| first step after (s) | total RSS (MiB) | load avg before | max deviation from offline / max abs x "
             "| runs "
             "| stopped cleanly |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in sorted({r["n"] for r in runs if r["mode"] == "lockstep"}):
        for layout in LAYOUTS:
            # Every run that completed its steps counts; a non-zero exit status at stop (a node that
            # needed SIGKILL in teardown) does not change what was measured while stepping.
            rs = [r for r in runs if r["mode"] == "lockstep" and r["n"] == n and r["layout"] == layout
                  and r.get("steps") and r["steps"] >= round(r["duration"] * r["rate_hz"])]
            if not rs:
                continue
            sps = ", ".join(f"{r['steps_per_s']:.1f}" for r in rs)
            lines.append(f"| {n} | {layout} | {_med(rs, 'steps_per_s'):.1f} ({sps}) | "
                         f"{_med(rs, 'step_latency_ms_median'):.1f} / {_med(rs, 'step_latency_ms_p99'):.1f} | "
                         f"{_med(rs, 'published_per_step'):.1f} / {_med(rs, 'deliveries_per_step'):.0f} | "
                         f"{_med(rs, 'time_to_first_step_s'):.1f} | {_med(rs, 'rss_total_mib'):.0f} | "
                         f"{_med(rs, 'loadavg_1min_before'):.1f} | "
                         f"{max(r.get('rel_dev_offline') or 0.0 for r in rs):.2g} | {len(rs)} | "
                         f"{sum(r.get('rc') == 0 for r in rs)} of {len(rs)} |")
    lines += ["", "| N | rate (Hz) | steps | late periods | late fraction | missing commands | load avg before "
              "| result |",
              "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        if r["mode"] != "realtime":
            continue
        ok = r.get("rc") == 0 and r.get("late_fraction", 1.0) < 0.01
        lines.append(f"| {r['n']} | {r['rate_hz']:g} | {r.get('steps')} | {r.get('late_periods')} | "
                     f"{r.get('late_fraction', float('nan')):.4f} | {r.get('missing_commands')} | "
                     f"{r.get('loadavg_1min_before', float('nan')):.1f} | "
                     f"{'< 1 % late' if ok else 'fails'} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "scripts" / "bench" / "results" / "graph.json"))
    ap.add_argument("--report", default=None, help="print the Markdown tables of a results file and exit")
    ap.add_argument("--n", type=int, nargs="+", default=[10, 20, 40])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--lockstep-duration", type=float, default=10.0, help="sim s per lockstep run (default 10)")
    ap.add_argument("--rt-duration", type=float, default=60.0)
    ap.add_argument("--rt-rates-10", type=float, nargs="+", default=[100, 75, 50, 25])
    ap.add_argument("--rt-rates-40", type=float, nargs="+", default=[50, 30, 20, 10, 5])
    ap.add_argument("--domain", type=int, default=30, help="ROS_DOMAIN_ID used (default 30)")
    a = ap.parse_args(argv)
    if a.report:
        print(report(a.report))
        return 0
    try:
        return bench(a)
    except SoftArmError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
