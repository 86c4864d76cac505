"""Benchmark of the synthesis steps and methods over N; writes the "## Synthesis" section of BENCHMARKS.md.

Usage (long: run in the background; resumable, results in scripts/bench/results/synthesis.json)::

    nohup nice -n 10 .venv/bin/python scripts/bench/synthesis.py > scripts/bench/results/synthesis.log 2>&1 &
    .venv/bin/python scripts/bench/synthesis.py --report-only     # rewrite the section from the JSON

Every case runs in a fresh subprocess (peak RSS = that process's ru_maxrss) with BLAS pinned by
threadpoolctl to ``--threads`` threads; wall time is the median of 3 runs (1 run when the first
takes longer than 60 s, as stated in the table). A case whose previous N took longer than
``--budget`` s / 16 is not run at the next N (the solvers here scale like N^4 or worse) and is
listed as skipped with that reason; each subprocess is killed after ``--budget`` s.

Cases: ``pstep_riccati`` (bounded-real P-step, fast), ``kstep`` (structured K-step SDP through
cvxpy and CVXOPT), ``kstep_lowrank`` (the same SDP by the rank-2 Schur complement solver,
``solver="lowrank"``, the default of Algorithms 1-3 and IV-A), ``pstep_sdp`` (the literal P-step SDP,
solver "auto"), ``alg1``/``alg2``/``alg3``
(iterations from K0 = -[I I], at most 10), ``init`` (IV-A), ``nonsmooth`` (through
``python -m synthesis --method nonsmooth --force``: the whole command, imports and report
included; its design time is the note), ``nonsmooth_1start`` (the same with ``--starts 0``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from common.atomic import atomic_file
from common.blas import blas_threads, threads_env
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

NS = (10, 20, 40, 80, 160)
CASES = ("pstep_riccati", "kstep", "kstep_lowrank", "pstep_sdp", "alg1", "alg2", "alg3", "init", "nonsmooth",
         "nonsmooth_1start")
SECTION = "## Synthesis"
#: The commands that produced the committed results (the section quotes them).
COMMANDS = ("nice -n 10 .venv/bin/python scripts/bench/synthesis.py "
            "--cases pstep_riccati,kstep,kstep_lowrank,pstep_sdp,alg1,alg2,alg3,init --threads 1",
            "nice -n 10 .venv/bin/python scripts/bench/synthesis.py --cases pstep_riccati,kstep,kstep_lowrank "
            "--ns 10,20,40 --threads 2",
            "nice -n 10 .venv/bin/python scripts/bench/synthesis.py --cases nonsmooth,nonsmooth_1start --threads 1",
            "nice -n 10 .venv/bin/python scripts/bench/synthesis.py --cases nonsmooth --ns 160 --threads 1 "
            "--budget 1800    # after removing the skipped nonsmooth/160 row")


def worker(case: str, n: int, threads: int) -> dict:
    import numpy as np
    from sim.params import ModelSpec
    from synthesis import paper
    from synthesis.kstep import kstep
    from synthesis.pstep import pstep_bounded_real, pstep_sdp
    from synthesis.plant import paper_plant
    from synthesis.structure import structure_mask
    spec = ModelSpec(n=n)
    plant = paper_plant(spec)
    K0 = -np.hstack([np.eye(n), np.eye(n)])
    out = {}
    with blas_threads(threads):
        if case in ("kstep", "kstep_lowrank"):
            P, _, _ = pstep_bounded_real(plant, K0, delta=1e-2, interior=0.9)
        t0 = time.perf_counter()
        if case == "pstep_riccati":
            P, g, info = pstep_bounded_real(plant, K0, delta=1e-2, interior=0.9)
            out["gamma"] = g
        elif case in ("kstep", "kstep_lowrank"):
            K, g, info = kstep(plant, P, structure_mask(n), solver="CVXOPT" if case == "kstep" else "lowrank")
            out["gamma"] = info["gamma_lmi"]
        elif case == "pstep_sdp":
            P, g, info = pstep_sdp(plant, K0, solver="auto")
            # The gamma that the returned P certifies, not the solver's objective value (a
            # first-order solver's can be far off: SCS reported 1.56 at N = 40 against 2.2486).
            out["gamma"] = info["gamma_lmi"]
            out["solver_gamma"] = g
            out["solver"] = info["solver"]
        elif case in ("alg1", "alg2", "alg3"):
            r = paper.design(plant, case, start_K=K0, max_iter=10)
            out.update(gamma=r.gamma_certified, iterations=r.iterations)
        elif case == "init":
            r = paper.initialise(plant)
            out["gamma"] = r.gamma
        elif case in ("nonsmooth", "nonsmooth_1start"):
            extra = ["--starts", "0"] if case == "nonsmooth_1start" else []
            with tempfile.TemporaryDirectory() as td:
                # --force: time the design even where it is unstable at 100 Hz (large N); the
                # spectral radius is recorded beside it.
                p = subprocess.run([sys.executable, "-m", "synthesis", "--n", str(n), "--method", "nonsmooth",
                                    "--force", "--no-figures", "--quiet", "--out", str(Path(td) / "g"), *extra],
                                   cwd=ROOT, capture_output=True, text=True)
                if p.returncode:
                    return {"skipped": (p.stderr.strip().splitlines() or ["failed"])[-1]}
                rep = json.loads((Path(td) / "g" / "report.json").read_text())
                out["gamma"] = rep.get("gamma_paper_plant")
                out["spectral_radius_zoh"] = rep.get("spectral_radius_zoh")
                out["design_s"] = rep.get("method_wall_time_s")
                out["iterations"] = rep.get("iterations")
        out["wall_s"] = time.perf_counter() - t0
    usage = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    out["peak_rss_mb"] = max(usage, kids) / 1024.0
    out["load_1min"] = os.getloadavg()[0]     # the machine is shared: record how busy it was
    return out


def run_case(case, n, threads, budget):
    env = dict(os.environ, **threads_env(threads), PYTHONPATH=child_pythonpath())
    try:
        p = subprocess.run([sys.executable, __file__, "--worker", case, str(n), str(threads)], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=budget)
    except subprocess.TimeoutExpired:
        return {"skipped": f"killed after {budget:.0f} s"}
    if p.returncode:
        return {"skipped": (p.stderr.strip().splitlines() or ["failed"])[-1][:200]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def measure(case, n, threads, budget):
    import statistics
    runs = []
    first = run_case(case, n, threads, budget)
    if "skipped" in first:
        return first
    runs.append(first)
    if first["wall_s"] < 60:
        for _ in range(2):
            r = run_case(case, n, threads, budget)
            if "skipped" not in r:
                runs.append(r)
    res = dict(first)
    res["wall_s"] = statistics.median(r["wall_s"] for r in runs)
    res["runs"] = len(runs)
    res["peak_rss_mb"] = max(r["peak_rss_mb"] for r in runs)
    return res


def _save(path, data):
    atomic_file(path, lambda f: f.write(json.dumps(data, indent=1).encode()))


def _reproduction(method, n=40, folder="reproduction_lowrank"):
    path = ROOT / "docs" / "data" / folder / f"{method}_n{n:02d}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def targets(data) -> list:
    """The speed targets beside what was measured (from this file and the N = 40
    reproduction with the default K-step solver, ``docs/data/reproduction_lowrank``)."""
    def wall(key):
        r = data.get(key)
        return None if r is None or "wall_s" not in r else r["wall_s"]

    def verdict(v, limit):
        return "not measured" if v is None else ("met" if v < limit else "not met")
    rows = []
    for label, v, limit in (("nonsmooth N = 40 (the CLI, two starts)", wall("nonsmooth/40/1"), 10.0),
                            ("nonsmooth N = 40, one start (`--starts 0`)", wall("nonsmooth_1start/40/1"), 10.0),
                            ("nonsmooth N = 160 (the CLI, two starts)", wall("nonsmooth/160/1"), 300.0),
                            ("nonsmooth N = 160, one start", wall("nonsmooth_1start/160/1"), 300.0)):
        rows.append((label, v, limit, ""))
    init = wall("init/40/1")
    rows.append(("IV-A at N = 40 (`init`)", init, 900.0, ""))
    for m in ("alg1", "alg2"):
        rows.append((f"Algorithm {m[-1]} at N = 40, 10 iterations from K0 = -[I I] (row `{m}` above)",
                     wall(f"{m}/40/1"), 60.0, "not the paper's start: a fixed amount of work"))
    for m, limit in (("alg1", 60.0), ("alg2", 60.0), ("alg3", 1800.0)):
        r = _reproduction(m)
        if r is None:
            rows.append((f"Algorithm {m[-1]} at N = 40", None, limit, "reproduction not run"))
            continue
        it = r.get("iteration_wall_time_s")
        what = "iterations" if m != "alg3" else "iterations (+ IV-A: total %.0f s)" % r.get("wall_time_s", float("nan"))
        v = it if m != "alg3" else r.get("wall_time_s")
        rows.append((f"Algorithm {m[-1]} at N = 40, {what}", v, limit,
                     f"from IV-A: {r.get('iterations')} iteration(s) to convergence, `docs/REPRODUCTION.md`"))
    out = ["", "**Targets** (wall time, s; the reproduction rows are single runs of "
                "`scripts/reproduce_paper.py --solver lowrank`):", "",
           "| target | measured (s) | limit (s) | verdict | note |", "|---|---|---|---|---|"]
    for label, v, limit, note in rows:
        out.append(f"| {label} | {'-' if v is None else f'{v:.1f}'} | {limit:.0f} | {verdict(v, limit)} | {note} |")
    return out


def write_section(data, bench_md: Path, command: str):
    lines = [SECTION, "", "Commands (in this order; resumable, results in `scripts/bench/results/synthesis.json`; "
             "`--report-only` rewrites this section from them):", ""] + [f"    {c}" for c in COMMANDS] + ["",
             "Machine: 2 cores; the committed rows were measured on 2026-12-13 between 05:40 and 07:14 UTC, "
             "at most one other single-threaded job alongside (see the load column); run under `nice -n 10`. "
             "Wall time: median of 3 runs "
             "(1 when a run exceeds 60 s: column `runs`); peak RSS of the subprocess.", "",
             "gamma: for `pstep_riccati` and `pstep_sdp`, the gamma that the returned P certifies with K0 = -[I I] "
             "(exact, from P: both columns must approach the norm of K0, 2.2486 at every N); "
             "for `kstep`, the exact LMI bound of the K-step's K with the Riccati P of K0; "
             "for `alg*`, the certified norm after at most 10 iterations from K0 "
             "(K-steps by the default `lowrank` solver); for `init`, that of IV-A's K0. "
             "`pstep_riccati` includes the bisection for the interior margin (one Hamiltonian eigenvalue problem "
             "per step) and the norm computation. Load: the 1-minute load average when the case ended. "
             "A load above about 2 means other work shared the 2 cores "
             "(times are then upper bounds). `init` (IV-A) runs with its own budget (`--budget-init`, "
             "default 1800 s: its target is 15 min at N = 40).", "",
             "| case | N | BLAS threads | wall (s) | runs | peak RSS (MB) | gamma | load (1 min) | note |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key in sorted(data, key=lambda k: (CASES.index(k.split("/")[0]), int(k.split("/")[1]), k.split("/")[2])):
        case, n, th = key.split("/")
        r = data[key]
        if "skipped" in r:
            lines.append(f"| {case} | {n} | {th} | - | - | - | - | - | {r['skipped']} |")
        else:
            g = r.get("gamma")
            load = f"{r['load_1min']:.1f}" if "load_1min" in r else "-"
            note = r.get("solver", "") + (f" {r['iterations']} iterations" if "iterations" in r else "")
            if r.get("solver_gamma") is not None:
                note += f" (solver's own value {r['solver_gamma']:.6f})"
            if r.get("design_s") is not None:
                note += f", design {r['design_s']:.1f} s (first run)"
            if r.get("spectral_radius_zoh") is not None:
                note += f", rho at 100 Hz {r['spectral_radius_zoh']:.6f}"
            lines.append(f"| {case} | {n} | {th} | {r['wall_s']:.2f} | {r['runs']} | {r['peak_rss_mb']:.0f} | "
                         f"{'-' if g is None else f'{g:.6f}'} | {load} | {note.strip()} |")
    ratio = []
    for case in CASES:
        for n in NS:
            a, b = data.get(f"{case}/{n}/1"), data.get(f"{case}/{n}/2")
            if a and b and "wall_s" in a and "wall_s" in b:
                ratio.append(f"{case} N={n}: 1 thread {a['wall_s']:.2f} s, 2 threads {b['wall_s']:.2f} s "
                             f"(ratio {b['wall_s'] / a['wall_s']:.2f})")
    if ratio:
        lines += ["", "BLAS threads (two threads / one thread):", ""] + [f"- {r}" for r in ratio]
    lines += targets(data)
    section = "\n".join(lines) + "\n\n"
    text = bench_md.read_text() if bench_md.exists() else "# Benchmarks\n\n"
    if SECTION in text:
        a = text.index(SECTION)
        rest = text[a + len(SECTION):]
        nxt = rest.find("\n## ")
        text = text[:a] + section + (rest[nxt + 1:] if nxt >= 0 else "")
    else:
        text = text.rstrip("\n") + "\n\n" + section
    atomic_file(bench_md, lambda f: f.write(text.encode()))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--worker", nargs=3, metavar=("CASE", "N", "THREADS"), help=argparse.SUPPRESS)
    p.add_argument("--cases", default=",".join(CASES))
    p.add_argument("--ns", default=",".join(map(str, NS)))
    p.add_argument("--threads", default="1", help="comma list of BLAS thread counts, e.g. 1,2")
    p.add_argument("--budget", type=float, default=600.0, help="seconds per subprocess (default 600)")
    p.add_argument("--budget-init", type=float, default=1800.0,
                   help="seconds per subprocess for the case init (IV-A; default 1800)")
    p.add_argument("--data", default=str(ROOT / "scripts" / "bench" / "results" / "synthesis.json"))
    p.add_argument("--bench-md", default=str(ROOT / "BENCHMARKS.md"))
    p.add_argument("--report-only", action="store_true")
    args = p.parse_args(argv)
    if args.worker:
        case, n, th = args.worker
        print(json.dumps(worker(case, int(n), int(th))))
        return 0
    cases = [c for c in args.cases.split(",") if c]
    bad = [c for c in cases if c not in CASES]
    if bad:
        print(f"error: --cases: unknown case {bad[0]!r} (choose from {', '.join(CASES)})", file=sys.stderr)
        return 2
    ns = [int(x) for x in args.ns.split(",")]
    threads = [int(x) for x in args.threads.split(",")]
    path = Path(args.data)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(path.read_text()) if path.exists() else {}
    command = "nice -n 10 .venv/bin/python scripts/bench/synthesis.py " + " ".join(
        a for a in (argv if argv is not None else sys.argv[1:]) if a != "--report-only")
    if not args.report_only:
        for case in cases:
            for th in threads:
                prev = None
                budget = args.budget_init if case == "init" else args.budget
                for n in ns:
                    key = f"{case}/{n}/{th}"
                    if key in data:
                        prev = data[key]
                        continue
                    if prev is not None and "skipped" in prev:
                        data[key] = {"skipped": f"not run: N={n // 2} was {prev['skipped']}"}
                    elif prev is not None and prev["wall_s"] > budget / 16:
                        data[key] = {"skipped": f"not run: N={n // 2} took {prev['wall_s']:.0f} s, "
                                                f"N^4 scaling predicts > {budget:.0f} s"}
                    else:
                        print(time.strftime("%H:%M:%S"), "running", key, flush=True)
                        data[key] = measure(case, n, th, budget)
                        print(time.strftime("%H:%M:%S"), key, json.dumps(data[key]), flush=True)
                    prev = data[key]
                    _save(path, data)
    write_section(data, Path(args.bench_md), command.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
