#!/usr/bin/env python
"""The value of talking to neighbours: diagonal vs tridiagonal (S) vs full K.

For N = 40 (paper model) and k_max in {1, 3, 10, 30, 100}, under the same box bound
``|k_ij| <= k_max``:

* the best certified H-infinity norm of the paper's plant (8) found by the structured
  nonsmooth method (continuous time), for K diagonal, K in S and K full;
* the tip settling time of the default (settle) method for the same three patterns.

Patterns are nested (diagonal in S in full), so each larger pattern also starts from the
smaller pattern's result: its value can only be better or equal. Results are appended to
``scripts/bench/results/neighbours_data.json`` after every design (a rerun resumes), and ``docs/NEIGHBOURS.md``
and ``docs/neighbours.png`` are rewritten each time.

Usage (from the repository root; long, run in the background)::

    OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/bench/neighbour_table.py &
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from common.blas import blas_threads  # noqa: E402

from common.errors import UnstableLoopWarning  # noqa: E402
from sim.params import ModelSpec  # noqa: E402
from sim.simulate import simulate  # noqa: E402
from synthesis.design import search_starts  # noqa: E402
from synthesis.hinf import closed_loop_norm  # noqa: E402
from synthesis.nonsmooth import GainMap, HinfObjective, diagonal_start, minimise  # noqa: E402
from synthesis.plant import paper_plant  # noqa: E402
from synthesis.sampled import SettlingObjective, spectral_radius_zoh  # noqa: E402
from synthesis.structure import diagonal_mask, full_mask, structure_mask  # noqa: E402
from common.atomic import atomic_file  # noqa: E402

K_MAXES = (1.0, 3.0, 10.0, 30.0, 100.0)
PATTERNS = ("diagonal", "tridiagonal", "full")
DATA = ROOT / "scripts" / "bench" / "results" / "neighbours_data.json"
MD = ROOT / "docs" / "NEIGHBOURS.md"
PNG = ROOT / "docs" / "neighbours.png"
COMMAND = "OPENBLAS_NUM_THREADS=1 nohup nice -n 10 .venv/bin/python scripts/bench/neighbour_table.py &"
# (the first two H-inf rows, diagonal and S at k_max = 1, were made with --hinf-random 2; the
# number of starts of every row is in scripts/bench/results/neighbours_data.json)


def _mask(pattern, n):
    return {"diagonal": diagonal_mask, "tridiagonal": structure_mask, "full": full_mask}[pattern](n)


def _atomic_write(path: Path, data: bytes):
    atomic_file(path, lambda f: f.write(data))


def run_one(spec, kind, pattern, k_max, prev_K, seed, maxiter, hinf_random=1):
    n = spec.n
    mask = _mask(pattern, n)
    gm = GainMap(n, mask)
    if kind == "hinf":
        obj = HinfObjective.from_plant(paper_plant(spec), gm)
        starts = [diagonal_start(n, gm, min(1.0, k_max), min(1.0, k_max))]
        n_random = hinf_random
    else:
        obj = SettlingObjective(spec, 0.01, gm)
        starts = search_starts(spec, gm, k_max, "settle")
        n_random = 1
    if prev_K is not None:
        starts.insert(0, np.asarray(prev_K)[mask])
    res = minimise(obj, k_max, starts=starts, n_random=n_random, seed=seed, maxiter=maxiter)
    K = res.K
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnstableLoopWarning)
        g = closed_loop_norm(paper_plant(spec), K)
    with np.errstate(over="ignore", invalid="ignore"):
        tr = simulate(spec, K)
    return {"kind": kind, "pattern": pattern, "k_max": k_max, "gamma_paper_plant": g,
            "objective_value": res.gamma_certified, "tip_settling_s": tr.settling_time(),
            "max_abs_u": float(np.abs(tr.u).max()), "max_abs_k": float(np.abs(K).max()),
            "spectral_radius_zoh_100hz": spectral_radius_zoh(spec, K, 0.01),
            "iterations": res.iterations, "wall_time_s": res.wall_time_s, "n_free": int(mask.sum()),
            "n_starts": res.options.get("n_starts"), "maxiter": maxiter,
            "K": K.tolist()}


def render(rows, n):
    def get(kind, pat, k):
        for r in rows:
            if r["kind"] == kind and r["pattern"] == pat and r["k_max"] == k:
                return r
        return None

    lines = ["# The value of talking to neighbours", "",
             f"N = {n}, paper beam model (`bc=paper`, no damping), the same box bound |k_ij| <= k_max "
             "for every pattern. Diagonal K: no communication; K in S: nearest neighbours (this "
             "project's design); full K: centralised. Larger patterns also start from the smaller "
             "pattern's result, so their objective values (gamma; the settling cost J) are never worse "
             "(the settling time itself is what J stands in for, and can differ by a few samples). "
             "Number of starts per entry: in the data file. Every gamma is the certified "
             "closed-loop H-infinity norm of the paper's plant (8) recomputed from the final K "
             "(`synthesis.hinf`, BBBS); settling is `sim.simulate.tip_settling_time` of the ZOH loop "
             "at 100 Hz from eq. (14).", "",
             f"Made by `{COMMAND}` (results in `scripts/bench/results/neighbours_data.json`, figure `docs/neighbours.png`).", "",
             "## Best certified gamma of the paper's plant (8) (structured nonsmooth method)", "",
             "| k_max | diagonal | K in S | full K | S: settling (s) | S: rho at 100 Hz |",
             "|---:|---:|---:|---:|---:|---:|"]
    for k in K_MAXES:
        cells = []
        for p in PATTERNS:
            r = get("hinf", p, k)
            cells.append(f"{r['gamma_paper_plant']:.4f}" if r else "...")
        r = get("hinf", "tridiagonal", k)
        extra = [f"{r['tip_settling_s']:.2f}", f"{r['spectral_radius_zoh_100hz']:.4f}"] if r else ["...", "..."]
        lines.append(f"| {k:g} | " + " | ".join(cells + extra) + " |")
    lines += ["", "## Tip settling time, s (default `settle` method: time-weighted quadratic cost of the "
              "ZOH loop at 100 Hz)", "",
              "| k_max | diagonal | K in S | full K | S: max abs u (m/s^2) | S: gamma paper plant |",
              "|---:|---:|---:|---:|---:|---:|"]
    for k in K_MAXES:
        cells = []
        for p in PATTERNS:
            r = get("settle", p, k)
            cells.append(f"{r['tip_settling_s']:.2f}" if r else "...")
        r = get("settle", "tridiagonal", k)
        extra = [f"{r['max_abs_u']:.1f}", f"{r['gamma_paper_plant']:.4f}"] if r else ["...", "..."]
        lines.append(f"| {k:g} | " + " | ".join(cells + extra) + " |")
    lines += ["", "Wall times (s) and iterations of each entry are in `scripts/bench/results/neighbours_data.json`.", ""]
    _atomic_write(MD, "\n".join(lines).encode())
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axs = plt.subplots(1, 2, figsize=(10, 4))
        for p, mk in zip(PATTERNS, "osd"):
            for ax, kind, key in ((axs[0], "hinf", "gamma_paper_plant"), (axs[1], "settle", "tip_settling_s")):
                pts = [(r["k_max"], r[key]) for r in rows if r["kind"] == kind and r["pattern"] == p]
                if pts:
                    pts.sort()
                    ax.semilogx(*zip(*pts), marker=mk, label=p)
        axs[0].set_ylabel("certified gamma, paper plant (8)")
        axs[1].set_ylabel("tip settling time (s), ZOH 100 Hz")
        for ax in axs:
            ax.set_xlabel("k_max")
            ax.grid(alpha=0.3, which="both")
            ax.legend()
        fig.suptitle(f"N = {n}: no communication (diagonal), neighbours (S), centralised (full)", fontsize=9)
        b = __import__("io").BytesIO()
        fig.savefig(b, format="png", dpi=110, bbox_inches="tight")
        _atomic_write(PNG, b.getvalue())
        plt.close(fig)
    except Exception as e:  # the table is the result; a figure failure must not lose it
        print(f"figure not written: {e}", file=sys.stderr)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--maxiter", type=int, default=300)
    ap.add_argument("--kinds", default="settle,hinf")
    ap.add_argument("--hinf-random", type=int, default=1, help="random starts of the H-inf designs")
    args = ap.parse_args(argv)
    spec = ModelSpec(n=args.n)
    rows = json.loads(DATA.read_text()) if DATA.exists() else []
    rows = [r for r in rows if r.get("n", args.n) == args.n]
    for kind in args.kinds.split(","):
        for k in K_MAXES:
            prev = None
            for p in PATTERNS:
                done = [r for r in rows if r["kind"] == kind and r["pattern"] == p and r["k_max"] == k]
                if done:
                    prev = done[0]["K"]
                    continue
                t = time.perf_counter()
                with blas_threads(1):
                    r = run_one(spec, kind, p, k, prev, args.seed, args.maxiter, args.hinf_random)
                r["n"] = args.n
                rows.append(r)
                prev = r["K"]
                _atomic_write(DATA, json.dumps(rows).encode())
                render(rows, args.n)
                print(f"{kind} {p} k_max={k:g}: gamma {r['gamma_paper_plant']:.5f} settling "
                      f"{r['tip_settling_s']:.2f} s ({time.perf_counter() - t:.0f} s)", flush=True)
    render(rows, args.n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
