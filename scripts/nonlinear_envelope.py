"""The validity envelope of a gain set on the Cosserat rod (docs/NONLINEAR.md "Validity envelope").

For each tip-load amplitude |w(L)|/L, Young's modulus factor, environment and actuator limit,
the closed loop u = clip(K x, -u_max, u_max) runs on the rod and on the linear plant (the
linear prediction: same gains, shape and limit, vacuum, E x1) for T s; one JSON line per case
is appended to OUT as it finishes (settling in three states, tip settling time, max |u|, the
deviation max |w_rod - w_lin| / max |w_lin|). ``--plot`` draws docs/figures/nonlinear_envelope.png
and prints the markdown table from OUT.

    nohup nice -n 19 .venv/bin/python scripts/nonlinear_envelope.py --gains DIR --out FILE.jsonl \
        [--amplitudes 0.001,0.01,0.1,0.3,0.6] [--e-factors 1] [--environments vacuum,matched-water,water] \
        [--u-max 30] [--T 20] &
    .venv/bin/python scripts/nonlinear_envelope.py --plot FILE.jsonl [FILE2.jsonl ...] \
        [--png docs/figures/nonlinear_envelope.png] [--tables-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from common.atomic import atomic_file  # noqa: E402


def run_case(spec, K, amplitude, e_factor, env_name, u_max, T, dt=0.01, shape="tip-load"):
    from sim.environment import ENVIRONMENTS
    from sim.plant import closed_loop, make_plant
    from sim.simulate import finite_max_abs, settling
    n = spec.n
    L = spec.params.L
    steps = int(round(T / dt))
    rod_spec = spec.replace(params=dataclasses.replace(spec.params, E=spec.params.E * e_factor))
    out = {"n": n, "bc": spec.bc, "initial_condition": shape, "amplitude_over_L": amplitude, "e_factor": e_factor,
           "environment": env_name,
           "u_max": u_max, "T": T}
    res = {}
    for kind, sp, env in (("linear", spec, ENVIRONMENTS["vacuum"]), ("cosserat", rod_spec, ENVIRONMENTS[env_name])):
        t0 = time.perf_counter()
        p = make_plant(kind, sp, dt, initial_condition=shape, amplitude=amplitude * L, environment=env)
        X, U, status = closed_loop(p, K, steps, u_max=u_max)
        U = U[:-1]                                    # the commands applied (the last row: K x at the end)
        t = dt * np.arange(X.shape[0])
        st = settling(t, X[:, n - 1], unstable=status != "completed")
        res[kind] = X
        out[kind] = {**st, "status": status, "max_abs_u": None if status != "completed" else finite_max_abs(U),
                     "wall_s": time.perf_counter() - t0}
    a, b = res["cosserat"], res["linear"]
    m = min(a.shape[0], b.shape[0])
    scale = float(np.max(np.abs(b[:m, :n])))
    out["deviation_from_linear"] = float(np.max(np.abs(a[:m, :n] - b[:m, :n])) / scale)
    return out


def _fmt(v):
    return "-" if v is None else f"{v:.3g}"


def _cell(c):
    """One case of the rod's closed loop: tip settling time, s, or its three-state status."""
    if c["settling_status"] == "settled":
        return f"{c['tip_settling_s']:.3g}"
    return "unstable" if c["settling_status"] == "unstable" else "n.s."


def _lin(r):
    """The linear prediction's tip settling of a case (the linear loop saturates too, at large loads)."""
    return "" if r is None else _cell(r["linear"])


def _design(r):
    return f"N={r['n']} bc={r['bc']}"


def _load(paths):
    rows = []
    for path in paths:
        rows += [json.loads(line) for line in open(path) if line.strip()]
    for r in rows:
        r.setdefault("initial_condition", "tip-load")
    return rows


ENV_ORDER = ("vacuum", "matched-water", "water")
#: What the figure's panels say (the tables keep the short names).
ENV_NAMES = {"vacuum": "vacuum: weightless, no fluid (the paper's arm)",
             "matched-water": "matched-water: density-matched fluid (neutrally\nbuoyant), "
                              "added mass C_a 1, drag C_d 1.2",
             "water": "water: fresh water, gravity (net weight 10 %),\nadded mass C_a 1, drag C_d 1.2"}
DESIGN_NAMES = {"bc=paper": "shipped gains_n40 (designed on bc=paper)",
                "bc=clamped": "gains_n40_clamped (designed on bc=clamped)"}


def plot(paths, png):
    """Draw the envelope of one or more designs (one data file each) and print the tables."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = _load(paths)
    designs = sorted({_design(r) for r in rows}, key=lambda d: ("clamped" in d, d))   # the shipped design first
    envs = [e for e in ENV_ORDER if any(r["environment"] == e for r in rows)]
    fig, axes = plt.subplots(len(designs), len(envs), figsize=(4.2 * len(envs) + 3.6, 3.5 * len(designs)),
                             squeeze=False, sharex=True, sharey=True)
    T = max(r["T"] for r in rows)
    colors = {10.0: "tab:red", 30.0: "tab:blue", 100.0: "tab:green"}
    styles = {0.5: ":", 1.0: "-", 2.0: (0, (5, 2))}
    dodge = {10.0: 10 ** -0.05, 30.0: 1.0, 100.0: 10 ** 0.05}
    markers = {10.0: "v", 30.0: "o", 100.0: "^"}
    for i, d in enumerate(designs):
        for j, env in enumerate(envs):
            ax = axes[i][j]
            sel = [r for r in rows if _design(r) == d and r["environment"] == env]
            for ic, mk in (("tip-load", "o"), ("paper", "*")):
                for umax, ef in sorted({(r["u_max"], r["e_factor"]) for r in sel if r["initial_condition"] == ic}):
                    cs = sorted((r for r in sel
                                 if (r["initial_condition"], r["u_max"], r["e_factor"]) == (ic, umax, ef)),
                                key=lambda r: r["amplitude_over_L"])
                    a = np.array([r["amplitude_over_L"] for r in cs])
                    ts = np.array([r["cosserat"]["tip_settling_s"] if r["cosserat"]["settling_status"] == "settled"
                                   else np.nan for r in cs], dtype=float)
                    lab = ("" if ic == "tip-load" else "paper shape, ") + f"u_max {umax:g}, E x{ef:g}"
                    col = colors.get(umax, "k") if ic == "tip-load" else "k"
                    if ic == "tip-load":
                        # the three limits side by side (they coincide wherever the limit is not reached)
                        a = a * dodge.get(umax, 1.0)
                        mk = markers.get(umax, "o")
                    ax.loglog(a, ts, marker=mk, ls=styles.get(ef, "-"), color=col, ms=4 if ic == "tip-load" else 8,
                              label=lab)
                    bad = np.isnan(ts)
                    if bad.any():
                        unst = np.array([r["cosserat"]["settling_status"] == "unstable" for r in cs])
                        for sel_bad, m2, yy in ((bad & ~unst, "x", 1.12), (bad & unst, "+", 1.3)):
                            if sel_bad.any():
                                ax.loglog(a[sel_bad], np.full(sel_bad.sum(), T * yy), m2, color=col, ms=7)
            lin = sorted({r["linear"]["tip_settling_s"] for r in sel if r["initial_condition"] == "tip-load"
                          and r["linear"]["settling_status"] == "settled"})
            if lin:
                # the linear prediction (design model, vacuum, E x1) from the same loads and limits
                ax.axhspan(lin[0] * 0.98, lin[-1] * 1.02, color="0.55", alpha=0.6, lw=0,
                           label="linear prediction (design model, vacuum, E x1)")
                span = f"{lin[0]:.2f}" + ("" if lin[0] == lin[-1] else f"-{lin[-1]:.2f}")
                ax.text(1.5e-3, lin[-1] * 0.72, f"linear: {span} s", fontsize=7, color="0.3")
            if env == "water":
                ax.text(0.02, 0.62, "0.6 L 'settles' only because the sag\nis inside 5 % of that initial deflection",
                        transform=ax.transAxes, fontsize=7)
            ax.set_title(f"{DESIGN_NAMES.get(d.split()[1], d)}\n{ENV_NAMES.get(env, env)}", fontsize=8)
            ax.grid(True, which="both", alpha=0.3)
            ax.set_ylim(0.3, 1.5 * T)
            if i == len(designs) - 1:
                ax.set_xlabel("initial tip deflection |w(L)| / L")
            if j == 0:
                ax.set_ylabel("rod tip settling time, s")
    seen = {}
    for ax in axes.flat:
        for hd, lb in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lb, hd)
    from matplotlib.lines import Line2D
    seen[f"not settled within T = {T:g} s (drawn at the top)"] = Line2D([], [], ls="", marker="x", color="k", ms=7)
    seen["unstable: diverged (drawn above)"] = Line2D([], [], ls="", marker="+", color="k", ms=7)
    fig.legend(list(seen.values()), list(seen.keys()), fontsize=7, loc="center right", handlelength=3.5,
               title="on the rod: u_max in m/s^2; E: the rod's\nYoung's modulus / the design's", title_fontsize=7)
    fig.suptitle(f"Closed loop u = clip(K x, +-u_max) of two N = 40 designs on the Cosserat rod: tip settling time "
                 f"(5 % band of |w_tip(0)|, T = {T:g} s) against the initial tip load\ncolour and marker: u_max "
                 "(10 left, 100 right of each load), line: E factor; black *: the paper's shape (its clamped part, "
                 "u_max 30, E x1); grey band: the linear prediction", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1.0 - 3.6 / (4.2 * len(envs) + 3.6), 0.92))
    atomic_file(png, lambda f: fig.savefig(f, format="png", dpi=110))
    tables(rows)


def tables(rows):
    """Print the markdown tables of docs/NONLINEAR.md "Validity envelope" from the cases ``rows``."""
    amps = sorted({r["amplitude_over_L"] for r in rows if r["initial_condition"] == "tip-load"})
    print("Tip load. Rod tip settling time, s, per initial |w(L)|/L (n.s.: not settled within T; unstable: "
          "diverged); max |u| (m/s^2) at the largest load; deviation from the linear prediction and the "
          "linear prediction's settling at the smallest and the largest load.\n")
    print("| design | environment | E | u_max | " + " | ".join(f"{a:g}" for a in amps)
          + f" | max \\|u\\| at {amps[-1]:g} | deviation at {amps[0]:g} / {amps[-1]:g} "
          f"| linear settling at {amps[0]:g} / {amps[-1]:g}, s |")
    print("|" + "---|" * (7 + len(amps)))
    def key(r):
        return _design(r), ENV_ORDER.index(r["environment"]), r["e_factor"], r["u_max"]

    tip = [r for r in rows if r["initial_condition"] == "tip-load"]
    for k in sorted({key(r) for r in tip}):
        cs = {r["amplitude_over_L"]: r for r in tip if key(r) == k}
        big, small = cs.get(amps[-1]), cs.get(amps[0])
        cells = [_cell(cs[a]["cosserat"]) if a in cs else "" for a in amps]
        any_r = next(iter(cs.values()))
        dev_s = f"{small['deviation_from_linear']:.3g}" if small else ""
        dev_b = f"{big['deviation_from_linear']:.3g}" if big else ""
        u_b = _fmt(big["cosserat"]["max_abs_u"]) if big else ""
        print(f"| {k[0]} | {any_r['environment']} | x{k[2]:g} | {k[3]:g} | " + " | ".join(cells)
              + f" | {u_b} | {dev_s} / {dev_b} | {_lin(small)} / {_lin(big)} |")
    pap = [r for r in rows if r["initial_condition"] == "paper"]
    if pap:
        print("\nThe paper's shape (eq. 14; on the rod its clamped part). Rod tip settling, s / max |u| / deviation "
              "from the linear loop from eq. (14) itself.\n")
        pa = sorted({r["amplitude_over_L"] for r in pap})
        print("| design | environment | E | u_max | " + " | ".join(f"{a:g}" for a in pa) + " |")
        print("|" + "---|" * (4 + len(pa)))
        for k in sorted({key(r) for r in pap}):
            cs = {r["amplitude_over_L"]: r for r in pap if key(r) == k}
            any_r = next(iter(cs.values()))
            cells = [f"{_cell(cs[a]['cosserat'])} / {_fmt(cs[a]['cosserat']['max_abs_u'])} / "
                     f"{cs[a]['deviation_from_linear']:.3g}" if a in cs else "" for a in pa]
            print(f"| {k[0]} | {any_r['environment']} | x{k[2]:g} | {k[3]:g} | " + " | ".join(cells) + " |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains")
    ap.add_argument("--out")
    ap.add_argument("--plot", default=None, nargs="+", metavar="FILE.jsonl",
                    help="draw the figure and print the tables from these data files (one per design)")
    ap.add_argument("--png", default="docs/figures/nonlinear_envelope.png")
    ap.add_argument("--tables-only", action="store_true", help="with --plot: print the tables, draw no figure")
    ap.add_argument("--amplitudes", default="0.001,0.01,0.1,0.3,0.6")
    ap.add_argument("--e-factors", default="1")
    ap.add_argument("--environments", default="vacuum,matched-water,water")
    ap.add_argument("--u-max", default="30")
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--initial-condition", default="tip-load",
                    help="tip-load (default) | paper (its clamped part on the rod; amplitudes up to 0.229 L)")
    args = ap.parse_args(argv)
    if args.plot:
        return tables(_load(args.plot)) if args.tables_only else plot(args.plot, args.png)
    from synthesis.gains import read_gain_dir
    from sim.params import ModelSpec
    gs = read_gain_dir(args.gains)
    n = gs.K.shape[0]
    spec = next(s for s in (ModelSpec(n=n, bc=bc) for bc in ("paper", "clamped")) if s.hash == gs.model_hash)
    done = set()
    if os.path.exists(args.out):
        for line in open(args.out):
            r = json.loads(line)
            done.add((r.get("initial_condition", "tip-load"), r["amplitude_over_L"], r["e_factor"], r["environment"],
                      r["u_max"]))
    for env in args.environments.split(","):
        for umax in (float(v) for v in args.u_max.split(",")):
            for ef in (float(v) for v in args.e_factors.split(",")):
                for a in (float(v) for v in args.amplitudes.split(",")):
                    if (args.initial_condition, a, ef, env, umax) in done:
                        continue
                    r = run_case(spec, gs.K, a, ef, env, umax, args.T, shape=args.initial_condition)
                    with open(args.out, "a") as f:
                        f.write(json.dumps(r) + "\n")
                    print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
