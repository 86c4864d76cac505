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
    .venv/bin/python scripts/nonlinear_envelope.py --plot FILE.jsonl [--png docs/figures/nonlinear_envelope.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run_case(spec, K, amplitude, e_factor, env_name, u_max, T, dt=0.01):
    from sim.params import W_MAX
    from sim.environment import ENVIRONMENTS
    from sim.plant import make_plant
    from sim.simulate import finite_max_abs, settling
    n = spec.n
    L = spec.params.L
    sat = (lambda u: np.clip(u, -u_max, u_max)) if math.isfinite(u_max) else (lambda u: u)
    steps = int(round(T / dt))
    rod_spec = spec.replace(params=dataclasses.replace(spec.params, E=spec.params.E * e_factor))
    out = {"n": n, "bc": spec.bc, "amplitude_over_L": amplitude, "e_factor": e_factor, "environment": env_name,
           "u_max": u_max, "T": T}
    res = {}
    for kind, sp, env in (("linear", spec, ENVIRONMENTS["vacuum"]), ("cosserat", rod_spec, ENVIRONMENTS[env_name])):
        t0 = time.perf_counter()
        p = make_plant(kind, sp, dt, initial_condition="tip-load", amplitude=amplitude * L, environment=env)
        X = [np.array(p.x)]
        U = []
        status = "completed"
        for k in range(steps):
            u = sat(K @ X[-1])
            U.append(u)
            X.append(np.array(p.step(u)))
            if not np.all(np.abs(X[-1][:n]) <= W_MAX):
                status = f"diverged at step {k + 1}"
                break
        X = np.array(X)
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


def plot(path, png):
    import matplotlib.pyplot as plt
    rows = [json.loads(line) for line in open(path) if line.strip()]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    keys = sorted({(r["environment"], r["u_max"], r["e_factor"]) for r in rows})
    for env, umax, ef in keys:
        sel = sorted((r for r in rows if (r["environment"], r["u_max"], r["e_factor"]) == (env, umax, ef)),
                     key=lambda r: r["amplitude_over_L"])
        a = [r["amplitude_over_L"] for r in sel]
        ts = [r["cosserat"]["tip_settling_s"] if r["cosserat"]["tip_settling_s"] is not None else np.nan for r in sel]
        dev = [r["deviation_from_linear"] for r in sel]
        lab = f"{env}, u_max {umax:g}, E x{ef:g}"
        axes[0].semilogx(a, ts, "o-", label=lab)
        axes[1].loglog(a, dev, "o-", label=lab)
    axes[0].set_xlabel("initial tip deflection |w(L)| / L (tip load)")
    axes[0].set_ylabel("rod closed loop: tip settling time, s (gap: not settled / unstable)")
    axes[1].set_xlabel("initial tip deflection |w(L)| / L (tip load)")
    axes[1].set_ylabel("max |w_rod - w_linear| / max |w_linear|")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"Shipped gains (N={rows[0]['n']}, bc={rows[0]['bc']}) on the Cosserat rod, T = {rows[0]['T']:g} s")
    fig.tight_layout()
    tmp = png + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, png)
    print("| \\|w(L)\\|/L | E | environment | u_max | rod settling | rod tip settling, s | rod max \\|u\\| | linear "
          "settling, s | deviation from linear |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: (r["environment"], r["u_max"], r["e_factor"], r["amplitude_over_L"])):
        c, li = r["cosserat"], r["linear"]
        print(f"| {r['amplitude_over_L']:g} | x{r['e_factor']:g} | {r['environment']} | {r['u_max']:g} | "
              f"{c['settling_status']} | {_fmt(c['tip_settling_s'])} | {_fmt(c['max_abs_u'])} | "
              f"{_fmt(li['tip_settling_s'])} | {r['deviation_from_linear']:.3g} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains")
    ap.add_argument("--out")
    ap.add_argument("--plot", default=None)
    ap.add_argument("--png", default="docs/figures/nonlinear_envelope.png")
    ap.add_argument("--amplitudes", default="0.001,0.01,0.1,0.3,0.6")
    ap.add_argument("--e-factors", default="1")
    ap.add_argument("--environments", default="vacuum,matched-water,water")
    ap.add_argument("--u-max", default="30")
    ap.add_argument("--T", type=float, default=20.0)
    args = ap.parse_args(argv)
    if args.plot:
        return plot(args.plot, args.png)
    from synthesis.gains import read_gain_dir
    from sim.params import ModelSpec
    gs = read_gain_dir(args.gains)
    n = gs.K.shape[0]
    spec = next(s for s in (ModelSpec(n=n, bc=bc) for bc in ("paper", "clamped")) if s.hash == gs.model_hash)
    done = set()
    if os.path.exists(args.out):
        for line in open(args.out):
            r = json.loads(line)
            done.add((r["amplitude_over_L"], r["e_factor"], r["environment"], r["u_max"]))
    for env in args.environments.split(","):
        for umax in (float(v) for v in args.u_max.split(",")):
            for ef in (float(v) for v in args.e_factors.split(",")):
                for a in (float(v) for v in args.amplitudes.split(",")):
                    if (a, ef, env, umax) in done:
                        continue
                    r = run_case(spec, gs.K, a, ef, env, umax, args.T)
                    with open(args.out, "a") as f:
                        f.write(json.dumps(r) + "\n")
                    print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
