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

from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[2]
LOCK = "/tmp/softarm-ros.lock"
#: Wall time after the graph is complete before the thread sample starts, and before the run's end it stops, s.
SAMPLE_MARGIN_S = 2.0
KEYS = ("steps", "steps_per_s", "late_periods", "overruns", "late_neighbour_steps", "late_commands",
        "missing_commands", "segments_declared_dead", "mode_switches", "cpu_ms_per_step", "recorder_gaps", "status")


def gains(n: int, work: Path) -> Path:
    """The fault-tolerant design for N at 100 Hz (``python -m synthesis``), made once."""
    out = work / f"gains_n{n}"
    if not (out / "K.npz").exists():
        subprocess.run([sys.executable, "-m", "synthesis", "--n", str(n), "--out", str(out), "--no-figures",
                        "--quiet"], cwd=ROOT, check=True)
    return out


def _threads(pid: int) -> dict:
    """tid -> (thread name, ns on a CPU so far) of every thread of ``pid`` (``/proc/PID/task/TID/schedstat``)."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                comm = f.read().strip()
            with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                ns = int(f.read().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        out[int(tid)] = (comm, ns)
    return out


def _sample(pids: dict) -> dict:
    return {"t": time.monotonic(), "procs": {role: _threads(pid) for role, pid in pids.items()}, "pids": dict(pids)}


def thread_cpu(a: dict, b: dict, pub_wall) -> dict:
    """CPU per simulator step of each process between two samples, split into the main thread (the
    Python loop: callbacks, executor, rcl calls) and the rest (Fast DDS's threads), ms per step.

    Steps in the window: the steps whose sensors went out between the two sample times
    (``run.npz`` ``pub_wall``, the same monotonic clock), overrun steps included by index.
    """
    w = np.asarray(pub_wall, dtype=float)
    idx = np.flatnonzero(np.isfinite(w))
    inside = idx[(w[idx] >= a["t"]) & (w[idx] <= b["t"])]
    if len(inside) < 2:
        return {}
    steps = int(inside[-1] - inside[0])
    span = float(w[inside[-1]] - w[inside[0]])
    scale = (b["t"] - a["t"]) / span if span > 0 else 1.0     # the window is a little longer than the steps' span
    res = {"window_s": b["t"] - a["t"], "window_steps": steps * scale}
    for role, after in b["procs"].items():
        before = a["procs"].get(role, {})
        pid = b["pids"][role]
        main = other = 0
        for tid, (comm, ns) in after.items():
            d = ns - before.get(tid, (comm, 0))[1]
            if tid == pid:
                main += d
            else:
                other += d
        res[role] = {"main": main / 1e6 / (steps * scale), "other": other / 1e6 / (steps * scale)}
    return res


def run_one(tree: Path, n: int, duration: float, g: Path, work: Path, domain: int, bag: bool,
            lock: bool = True, mode: str = "realtime", extra=()) -> dict:
    out = work / f"run_{tree.name}_{time.time_ns()}"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = child_pythonpath(root=tree)
    argv = (["flock", LOCK] if lock else []) + [
        sys.executable, str(tree / "scripts/spawn.py"), "--n", str(n), "--gains", str(g),
        "--mode", mode, "--duration", str(duration), "--domain-id", str(domain), "--out", str(out),
        "--no-plot", "--quiet"] + ([] if bag else ["--no-bag"]) + list(extra)
    t0 = time.time()
    logf = open(work / f"{out.name}.log", "w+")
    p = subprocess.Popen(argv, cwd=tree, env=env, stdout=logf, stderr=subprocess.STDOUT, text=True)
    # Two samples of every thread's CPU clock, SAMPLE_MARGIN_S after the graph is complete and
    # before its end (the steady state, without start-up and teardown).
    samples, t_ready, load = [], None, None
    while p.poll() is None:
        time.sleep(0.1)
        if t_ready is None and (out / "started.json").exists():
            t_ready = time.monotonic()
            load = os.getloadavg()
        if t_ready is None:
            continue
        due = [t_ready + SAMPLE_MARGIN_S, t_ready + max(SAMPLE_MARGIN_S + 1.0, duration - SAMPLE_MARGIN_S)]
        if len(samples) < 2 and time.monotonic() >= due[len(samples)]:
            try:
                pids = json.loads((out / "spawn.json").read_text())["pids"]
            except (OSError, ValueError, KeyError):
                continue
            samples.append(_sample(pids))
    logf.seek(0)
    log = logf.read()
    logf.close()
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        s = {}
    threads = {}
    if len(samples) == 2:
        try:
            with np.load(out / "run.npz") as z:
                threads = thread_cpu(samples[0], samples[1], z["pub_wall"])
        except (OSError, KeyError, ValueError):
            pass
    r = {"tree": str(tree), "n": n, "duration": duration, "bag": bag, "mode": mode, "extra": list(extra),
         "rc": p.returncode, "wall_s": time.time() - t0, "loadavg_at_start": load, "loadavg_after": os.getloadavg(),
         **{k: s.get(k) for k in KEYS}, "thread_cpu_ms_per_step": _roles(threads)}
    if p.returncode != 0:
        r["stderr"] = log[-600:]
    return r


def _roles(threads: dict) -> dict:
    """Per role (simulator, recorder, segments' median and max) the main-thread and other-thread ms per step."""
    if not threads:
        return {}
    out = {k: threads[k] for k in ("beam_simulator", "recorder") if k in threads}
    segs = [v for k, v in threads.items() if k.startswith("segment_")]
    if segs:
        for part in ("main", "other"):
            vals = sorted(v[part] for v in segs)
            out.setdefault("segments_median", {})[part] = float(np.median(vals))
            out.setdefault("segments_max", {})[part] = vals[-1]
    out["window_steps"] = threads["window_steps"]
    return out


def report(path: Path, labels: dict | None = None) -> str:
    """The BENCHMARKS.md table of a results file: medians per (tree, N, mode, bag, extra flags)."""
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    lines = ["| tree | N | mode | bag | flags | runs | steps/s | late % | overruns % | late neighbour steps | missing "
             "| dead (runs) | mode switches | CPU/step sim, seg median, rec (ms) | main thread sim, seg median (ms) "
             "| load (1 min) |", "|" + "---|" * 16]
    groups = {}
    for r in rows:
        key = (r["tree"], r["n"], r.get("mode", "realtime"), r["bag"], " ".join(r.get("extra") or []))
        groups.setdefault(key, []).append(r)
    for (tree, n, mode, bag, extra), rs in groups.items():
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
        th = [r.get("thread_cpu_ms_per_step") for r in rs if r.get("thread_cpu_ms_per_step")]
        th_txt = ", ".join(f"{np.median([t[k]['main'] for t in th if k in t]):.2f}" if any(k in t for t in th) else "n/a"
                           for k in ("beam_simulator", "segments_median")) if th else "n/a"
        dead = sum(1 for r in rs if r.get("segments_declared_dead"))
        name = (labels or {}).get(tree, Path(tree).name)
        lines.append(f"| {name} | {n} | {mode} | {'on' if bag else 'off'} | {extra or '-'} | {len(rs)} | "
                     f"{med('steps_per_s'):.1f} | {late:.2f} | {over:.2f} | {med('late_neighbour_steps'):.0f} | "
                     f"{med('missing_commands'):.0f} | {dead} | {med('mode_switches'):.0f} | {cpu_txt} | {th_txt} | "
                     f"{np.median([r['loadavg_after'][0] for r in rs]):.1f} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, help="the other checkout (e.g. a worktree at 738353c)")
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--gains", type=Path, default=None, help="gain directory (default: designed once for --n)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    bag = ap.add_mutually_exclusive_group()
    bag.add_argument("--no-bag", action="store_true")
    bag.add_argument("--both-bag", action="store_true",
                     help="each round runs every tree with and without the bag (interleaved)")
    ap.add_argument("--spawn-args", default="", help="more spawn.py flags for every run, e.g. '--rt-priority 50'")
    ap.add_argument("--domain-id", type=int, default=30)
    ap.add_argument("--out", type=Path, default=ROOT / "scripts" / "bench" / "results" / "realtime.json")
    ap.add_argument("--report", type=Path, default=None)
    ap.add_argument("--label", action="append", default=[], metavar="PATH=NAME",
                    help="--report: show tree PATH as NAME")
    ap.add_argument("--no-lock", action="store_true",
                    help="do not take the graph lock per run (the whole benchmark already runs under it)")
    a = ap.parse_args()
    if a.report is not None:
        print(report(a.report, dict(x.split("=", 1) for x in a.label)))
        return 0
    work = Path(tempfile.mkdtemp(prefix="bench-realtime-"))
    g = a.gains.resolve() if a.gains else gains(a.n, work)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    trees = [ROOT] + ([a.base.resolve()] if a.base else [])
    bags = [True, False] if a.both_bag else [not a.no_bag]
    cases = [(t, b) for b in bags for t in trees]
    for i in range(a.runs):
        for tree, with_bag in (cases if i % 2 == 0 else cases[::-1]):
            r = run_one(tree, a.n, a.duration, g, work, a.domain_id, with_bag, lock=not a.no_lock, mode=a.mode,
                        extra=a.spawn_args.split())
            print(json.dumps(r), flush=True)
            with open(a.out, "a") as f:
                f.write(json.dumps(r) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
