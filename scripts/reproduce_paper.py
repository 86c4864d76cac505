"""Reproduce the paper's Sec. V at N = 40: Algorithms 1-3 (and the other methods), table and figures.

Usage::

    nice -n 10 env OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/reproduce_paper.py [--n 40]
        [--methods alg1,alg2,alg3,nonsmooth,sampled,default] [--data docs/data/reproduction]
        [--figures docs/figures] [--doc docs/REPRODUCTION.md] [--report-only]

Resumable: the initialisation IV-A is cached in ``DATA/init_nNN.npz`` and every method's
result in ``DATA/<method>_nNN.json`` (K included); an existing file is reused, so a killed
run continues where it stopped. ``--report-only`` only rebuilds the table and figures.
Methods other than alg1-3 are run through ``python -m synthesis`` (skipped, and said so,
where that CLI or method does not exist yet).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.params import ModelSpec  # noqa: E402
from sim.simulate import DEFAULT_DT, DEFAULT_T, paper_initial_condition, simulate, tip_settling_time, zoh  # noqa: E402
from common.atomic import atomic_file  # noqa: E402

PAPER_GAMMA = {"alg1": 1.42, "alg2": 1.05, "alg3": 2.31}
LABEL = {"alg1": "Algorithm 1", "alg2": "Algorithm 2", "alg3": "Algorithm 3", "nonsmooth": "nonsmooth",
         "sampled": "sampled", "default": "default design"}
PAPER_FIG = {"alg1": "3", "alg2": "4", "alg3": "5"}


def _atomic_json(path: Path, obj):
    atomic_file(path, lambda f: f.write(json.dumps(obj, indent=1, default=float).encode()))


def continuous_response(spec, K, T=DEFAULT_T, dt=DEFAULT_DT):
    """Exact samples of the *continuous* closed loop x' = (A + B K) x from eq. (14) (the paper's lsim)."""
    from sim.beam import state_space
    A, B, _, _ = state_space(spec)
    Acl = A + B @ K
    Ad, _ = zoh(Acl, B, dt)
    steps = int(round(T / dt))
    X = np.empty((steps + 1, A.shape[0]))
    X[0] = paper_initial_condition(spec)
    for k in range(steps):
        X[k + 1] = Ad @ X[k]
    return dt * np.arange(steps + 1), X, X @ K.T


def metrics(spec, plant, K):
    """Certified gamma, max|k|, settling and max|u| (continuous loop), 100 Hz spectral radius."""
    from synthesis.hinf import closed_loop_norm
    from sim.beam import state_space
    n = spec.n
    t, X, U = continuous_response(spec, K)
    A, B, _, _ = state_space(spec)
    Ad, Bd = zoh(A, B, DEFAULT_DT)
    rho = float(np.abs(np.linalg.eigvals(Ad + Bd @ K)).max())
    out = {"gamma_certified": closed_loop_norm(plant, K), "max_abs_k": float(np.abs(K).max()),
           "tip_settling_s": tip_settling_time(t, X[:, n - 1]), "max_abs_u": float(np.abs(U).max()),
           "spectral_radius_zoh_100hz": rho}
    if rho < 1:
        tr = simulate(spec, K)
        out["tip_settling_100hz_s"] = tr.settling_time()
        out["max_abs_u_100hz"] = float(np.abs(tr.u).max())
    return out


def run_paper_method(method, spec, plant, data: Path, log, max_time_s=None, solver="auto"):
    from synthesis import paper
    init_path = data / f"init_n{spec.n:02d}.npz"
    if init_path.exists():
        init = paper.InitResult.load(init_path)
        log(f"init: reused {init_path.name} ({init.wall_time_s:.0f} s when computed)")
    else:
        log("init IV-A: running")
        init = paper.initialise(plant, solver=solver, progress=lambda text: log("  init " + text))
        atomic_file(init_path, init.save)
        log(f"init: {init.wall_time_s:.0f} s, gamma {init.gamma:.6f}")
    res = paper.design(plant, method, init=init, max_time_s=max_time_s, solver=solver,
                       progress=lambda text: log(f"  {method} " + text))
    return {"K": res.K.tolist(), "gamma_lmi": res.gamma_lmi, "iterations": res.iterations,
            "wall_time_s": res.wall_time_s, "init_wall_time_s": res.options["init_wall_time_s"],
            "iteration_wall_time_s": res.options["iteration_wall_time_s"], "converged": res.converged,
            "message": res.message, "history": [h.to_dict() for h in res.history],
            "options": res.options}


def run_cli_method(method, spec, data: Path, log):
    """Other methods through ``python -m synthesis`` (the project's synthesis CLI)."""
    if not (ROOT / "synthesis" / "__main__.py").exists():
        return {"unavailable": "python -m synthesis does not exist yet"}
    with tempfile.TemporaryDirectory(dir=data) as td:
        out = Path(td) / "gains"
        cmd = [sys.executable, "-m", "synthesis", "--n", str(spec.n), "--out", str(out)]
        if method != "default":
            cmd += ["--method", method]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            return {"unavailable": (p.stderr.strip().splitlines() or ["exit %d" % p.returncode])[-1],
                    "command": " ".join(cmd[1:])}
        K = np.load(out / "K.npz")["K"]
        rep = json.loads((out / "report.json").read_text())
    return {"K": K.tolist(), "gamma_lmi": rep.get("gamma_lmi"), "iterations": rep.get("iterations"),
            "wall_time_s": rep.get("wall_time_s", wall), "method_reported": rep.get("method"),
            "command": "python " + " ".join(cmd[1:]), "history": []}


def compute(args, log):
    from synthesis.plant import paper_plant
    spec = ModelSpec(n=args.n)
    plant = paper_plant(spec)
    data = Path(args.data)
    data.mkdir(parents=True, exist_ok=True)
    for method in args.methods:
        path = data / f"{method}_n{spec.n:02d}.json"
        if path.exists() and "unavailable" not in json.loads(path.read_text()):
            log(f"{method}: reused {path.name}")
            continue
        log(f"{method}: running")
        r = run_paper_method(method, spec, plant, data, log, args.max_time, args.solver) if method in PAPER_GAMMA else \
            run_cli_method(method, spec, data, log)
        if "K" in r:
            r.update(metrics(spec, plant, np.asarray(r["K"])))
        r.update({"method": method, "n": spec.n, "model_hash": spec.hash})
        _atomic_json(path, r)
        keys = ('gamma_certified', 'max_abs_k', 'tip_settling_s', 'wall_time_s', 'unavailable')
        log(f"{method}: done {json.dumps({k: r.get(k) for k in keys}, default=float)}")


def gain_growth(data: Path, figs: Path, n=10, max_iter=30, log=print):
    """Algorithm 1 from the bounded K0 = -[I I] at small N: gamma falls as max|k| grows."""
    import matplotlib.pyplot as plt
    from synthesis import paper
    from synthesis.plant import paper_plant
    path = data / f"gain_growth_n{n:02d}.json"
    if path.exists():
        g = json.loads(path.read_text())
    else:
        plant = paper_plant(ModelSpec(n=n))
        K0 = -np.hstack([np.eye(n), np.eye(n)])
        r = paper.design(plant, "alg1", start_K=K0, max_iter=max_iter, eps=1e-6)
        hp = [(h, k) for h, k in zip(r.history, r.options["max_abs_k_history"]) if h.step in ("start-P", "P")]
        g = {"n": n, "start": "K0 = -[I I]", "method": "alg1", "eps": 1e-6, "max_iter": max_iter,
             "iteration": [h.iteration for h, _ in hp], "gamma_certified": [h.gamma_certified for h, _ in hp],
             "gamma_lmi": [h.gamma_lmi for h, _ in hp], "max_abs_k": [k for _, k in hp]}
        _atomic_json(path, g)
    fig, a1 = plt.subplots(figsize=(6.5, 4))
    a1.plot(g["iteration"], g["gamma_certified"], "o-", color="C1", label="certified gamma")
    a1.axhline(1.0, color="k", lw=0.5, ls="--")
    a1.set_xlabel("iteration of Algorithm 1")
    a1.set_ylabel("certified gamma (infimum 1, dashed)")
    a2 = a1.twinx()
    a2.plot(g["iteration"], g["max_abs_k"], "s-", color="C0", label="max |K_ij|")
    a2.set_ylabel("max |K_ij|")
    a1.set_title(f"N = {g['n']}, from K0 = -[I I]: gamma falls only as the gains grow")
    fig.legend(loc="upper center", bbox_to_anchor=(0.5, 0.8), fontsize=8)
    fig.tight_layout()
    fig.savefig(figs / f"gain_growth_n{g['n']:02d}.png", dpi=110)
    plt.close(fig)
    return g


def _fmt(v, f="{:.4f}"):
    return "-" if v is None else (f.format(v) if isinstance(v, (int, float)) and np.isfinite(v) else str(v))


def _settling(ts) -> str:
    """The tip settling of the continuous loop: seconds, or "not settled within 20 s" (the time
    ``tip_settling_time`` returns then is the horizon, not a settling time)."""
    if ts is None or not np.isfinite(ts):
        return "-"
    return f"not settled within {DEFAULT_T:g} s" if ts >= DEFAULT_T else f"{ts:.2f}"


TABLE_HEADER = ("| method | paper gamma | certified gamma | LMI bound | max abs k | tip settling (s) | "
                "max abs u (m/s^2) | spectral radius, 100 Hz ZOH | wall time (s) | iterations |\n"
                "|---|---|---|---|---|---|---|---|---|---|")


def method_rows(data: Path, n: int, methods) -> tuple:
    """(table rows, {method: result}) of the cached results ``data/<method>_nNN.json``."""
    rows, done = [], {}
    for method in methods:
        path = Path(data) / f"{method}_n{n:02d}.json"
        if not path.exists():
            rows.append(f"| {LABEL[method]} | {PAPER_GAMMA.get(method, '-')} | not run yet | | | | | | | |")
            continue
        r = json.loads(path.read_text())
        if "unavailable" in r:
            rows.append(f"| {LABEL[method]} | - | not available: {r['unavailable']} | | | | | | | |")
            continue
        done[method] = r
        rho = r.get("spectral_radius_zoh_100hz")
        label = LABEL[method] + (f" (`{r['method_reported']}`)" if r.get("method_reported") else "")
        rows.append("| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |".format(
            label, PAPER_GAMMA.get(method, "-") if n == 40 else "-", _fmt(r["gamma_certified"], "{:.5f}"),
            _fmt(r.get("gamma_lmi"), "{:.5f}"), _fmt(r["max_abs_k"], "{:.1f}"), _settling(r["tip_settling_s"]),
            _fmt(r["max_abs_u"], "{:.1f}"), _fmt(rho, "{:.4f}") + ("" if rho is None or rho < 1 else " (unstable)"),
            _fmt(r["wall_time_s"], "{:.0f}") + (f" ({r['iteration_wall_time_s']:.0f} iter.)"
                                                if "iteration_wall_time_s" in r else ""),
            _fmt(r.get("iterations"), "{}")))
    return rows, done


def table(data: Path, n: int, methods) -> str:
    """The markdown table of the cached results with the line saying where they come from (what
    ``report`` writes between the doc's markers; ``scripts/make_docs.py`` checks it)."""
    rows, done = method_rows(data, n, methods)
    try:
        rel = Path(data).resolve().relative_to(ROOT)
    except ValueError:
        rel = Path(data)
    solvers = sorted({str(r.get("options", {}).get("solver")) for m, r in done.items() if m.startswith("alg")})
    caption = (f"Source: `{rel}/<method>_n{n:02d}.json` (cached by `scripts/reproduce_paper.py --n {n}`"
               + (f", K-step solver {', '.join(solvers)}" if solvers else "") + f"); model: the paper's beam, "
               f"N = {n}, plant (8); tip settling and max abs u: the continuous loop from (14) over "
               f"{DEFAULT_T:g} s; spectral radius: the nominal loop at 100 Hz ZOH.")
    return caption + "\n\n" + TABLE_HEADER + "\n" + "\n".join(rows)


def report(args, log):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    spec = ModelSpec(n=args.n)
    data, figs = Path(args.data), Path(args.figures)
    figs.mkdir(parents=True, exist_ok=True)
    rows, done = method_rows(data, spec.n, args.methods)
    for method, r in done.items():
        h = r.get("history") or []
        if h:
            fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
            x = np.arange(len(h))
            # a history entry holds only the quantities its step computed (synthesis.result.HistoryEntry)
            gl = np.array([e.get("gamma_lmi", np.nan) for e in h], dtype=float)
            gc = np.array([e.get("gamma_certified", np.nan) for e in h], dtype=float)
            a1.semilogy(x, gl - 1, ".-", label="LMI bound of the iterate (10), gamma_lmi - 1")
            a1.semilogy(x, gc - 1, ".-", label="certified closed-loop norm, gamma - 1")
            ninit = sum(1 for e in h if e["iteration"] == 0)
            a1.axvline(ninit - 0.5, color="k", lw=0.5)
            a1.set_xlabel("half-step (initialisation IV-A left of the line, then K / P steps)")
            a1.set_ylabel("gamma - 1")
            a1.set_title(f"{LABEL[method]}: gamma per half-step (cf. Fig. {PAPER_FIG.get(method, '-')}a)")
            a1.legend(fontsize=8)
            km = r.get("options", {}).get("max_abs_k_history")
            if km:
                a2.semilogy(np.arange(len(km)), km, ".-")
                a2.axvline(ninit - 0.5, color="k", lw=0.5)
                a2.set_xlabel("half-step")
                a2.set_ylabel("max |K_ij|")
                a2.set_title("gain growth")
            fig.tight_layout()
            fig.savefig(figs / f"reproduction_{method}_convergence.png", dpi=110)
            plt.close(fig)
        K = np.asarray(r["K"])
        t, X, U = continuous_response(spec, K)
        from sim.beam import node_positions
        xs = node_positions(spec)
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
        im = a1.pcolormesh(t, xs, X[:, :spec.n].T, shading="auto", cmap="RdBu_r", vmin=-1, vmax=1)
        fig.colorbar(im, ax=a1, label="w (m)")
        a1.set_xlabel("t (s)")
        a1.set_ylabel("x (m)")
        a1.set_title(f"{LABEL[method]}: closed-loop w(x, t) from (14) (cf. Fig. {PAPER_FIG.get(method, '-')}b)")
        a2.plot(t, X[:, spec.n - 1], label="tip w(L, t)")
        a2.axhline(0.05 * X[0, spec.n - 1], color="k", lw=0.5, ls="--")
        a2.axhline(-0.05 * X[0, spec.n - 1], color="k", lw=0.5, ls="--")
        a2.set_xlim(0, 5)
        a2.set_xlabel("t (s)")
        a2.set_ylabel("m")
        ts = r["tip_settling_s"]
        a2.set_title(f"tip; settles (5 %) at {ts:.2f} s" if ts < DEFAULT_T else
                     f"tip; not settled (5 %) within {DEFAULT_T:.0f} s")
        fig.tight_layout()
        fig.savefig(figs / f"reproduction_{method}_response.png", dpi=110)
        plt.close(fig)
    gg = gain_growth(data, figs)
    log("gain growth (N=%d): gamma %s, max|k| %s" % (gg["n"], [round(x, 4) for x in gg["gamma_certified"]],
                                                    [round(x, 2) for x in gg["max_abs_k"]]))
    text_table = table(data, spec.n, args.methods)
    doc = Path(args.doc)
    if doc.exists():
        text = doc.read_text()
        a, b = f"<!-- {args.tag}:start -->", f"<!-- {args.tag}:end -->"
        if a in text and b in text:
            text = text[:text.index(a) + len(a)] + "\n" + text_table + "\n" + text[text.index(b):]
            atomic_file(doc, lambda f: f.write(text.encode()))
    print(text_table)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=40)
    p.add_argument("--methods", default="alg1,alg2,alg3,nonsmooth,sampled,default")
    p.add_argument("--data", default=str(ROOT / "docs" / "data" / "reproduction"))
    p.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    p.add_argument("--doc", default=str(ROOT / "docs" / "REPRODUCTION.md"))
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--solver", default="auto",
                   help="LMI solver of the K-steps (synthesis.sdp.SOLVERS; default auto = lowrank first)")
    p.add_argument("--tag", default="table",
                   help="the table goes between <!-- TAG:start --> and <!-- TAG:end --> of --doc")
    p.add_argument("--max-time", type=float, default=1800.0,
                   help="wall-time cap of each algorithm's iterations, s (default 1800: the Alg. 3 target)")
    args = p.parse_args(argv)
    args.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in args.methods if m not in LABEL]
    if bad:
        print(f"error: --methods: unknown method {bad[0]!r} (choose from {', '.join(LABEL)})", file=sys.stderr)
        return 2

    def log(msg):
        print(time.strftime("%H:%M:%S"), msg, flush=True)
    if not args.report_only:
        compute(args, log)
    report(args, log)
    return 0


if __name__ == "__main__":
    sys.exit(main())
