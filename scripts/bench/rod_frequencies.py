"""The rod's small-amplitude frequencies against resolution and shear modulus (docs/NONLINEAR.md "Validation").

For each shear modulus G (factor of E) and rod resolution (elements per segment at N = 20), the
rod is released from a 1 mm tip load and omega_1, omega_2 are fitted to the modal coordinates
over T s (``sim.rod_check.plant_frequencies``); each is compared with the exact Euler-Bernoulli
cantilever and with it times the first-order rotary-inertia and shear factor of Rayleigh's
quotient (``sim.rod_check.timoshenko_factor``). One JSON line per case is appended to OUT as it
finishes (a rerun skips the cases already there); ``--table`` prints the markdown table.

    nohup nice -n 19 .venv/bin/python scripts/bench/rod_frequencies.py --out scripts/bench/results/rod_frequencies.jsonl &
    .venv/bin/python scripts/bench/rod_frequencies.py --table scripts/bench/results/rod_frequencies.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def run_case(n, m, g_factor, T):
    from sim.params import ModelSpec
    from sim.plant import make_plant
    from sim.rod_check import plant_frequencies, timoshenko_factor
    spec = ModelSpec(n=n, bc="clamped")
    p = spec.params
    G = g_factor * p.E
    t0 = time.perf_counter()
    rod = make_plant("cosserat", spec, 0.1, initial_condition="tip-load", amplitude=1e-3,
                     rod={"elements_per_segment": m, "shear_modulus": G})
    f = plant_frequencies(rod, spec, T)
    out = {"n": n, "elements": rod.n_elem, "elements_per_segment": m, "G_over_E": g_factor, "T": T,
           "substeps": rod.substeps, "wall_s": None}
    for k in (1, 2):
        w, e = f[k]
        out[f"omega_{k}"] = w
        out[f"omega_{k}_euler_bernoulli"] = e
        out[f"rayleigh_factor_{k}"] = timoshenko_factor(p, k, G)
        out[f"rotary_factor_{k}"] = timoshenko_factor(p, k, G, shear=False)
    out["wall_s"] = time.perf_counter() - t0
    return out


def table(path):
    rows = [json.loads(line) for line in open(path) if line.strip()]
    rows.sort(key=lambda r: (r["G_over_E"], r["elements"]))
    print("Rod, N = 20, released from a 1 mm tip load, omega_k fitted over "
          f"{rows[0]['T']:g} s. Error of omega_k against the exact Euler-Bernoulli cantilever (EB) and "
          "against EB times the Rayleigh rotary-inertia + shear factor (R+S; G = E/3: mode 1 "
          f"{100 * (rows[0]['rayleigh_factor_1'] - 1):+.3f} %, "
          f"mode 2 {100 * (rows[0]['rayleigh_factor_2'] - 1):+.3f} %).\n")
    print("| G | elements | internal steps / 0.1 s | R+S factor omega_1 / omega_2 | omega_1 vs EB | omega_1 vs R+S "
          "| omega_2 vs EB | omega_2 vs R+S |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        g = "E/3" if abs(r["G_over_E"] - 1 / 3) < 1e-9 else f"{r['G_over_E']:g} E"
        cells = []
        for k in (1, 2):
            w, e, fac = r[f"omega_{k}"], r[f"omega_{k}_euler_bernoulli"], r[f"rayleigh_factor_{k}"]
            cells += [f"{100 * (w / e - 1):+.3f} %", f"{100 * (w / (e * fac) - 1):+.3f} %"]
        print(f"| {g} | {r['elements']} | {r['substeps']} | {100 * (r['rayleigh_factor_1'] - 1):+.3f} % / "
              f"{100 * (r['rayleigh_factor_2'] - 1):+.3f} % | " + " | ".join(cells) + " |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    ap.add_argument("--table", default=None, metavar="FILE.jsonl")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--elements-per-segment", default="2,4,8,16")
    ap.add_argument("--g-factors", default="0.333333333333,50", help="G / E values (default E/3 and 50 E)")
    ap.add_argument("--T", type=float, default=70.0)
    args = ap.parse_args(argv)
    if args.table:
        return table(args.table)
    done = set()
    if os.path.exists(args.out):
        done = {(r["elements_per_segment"], round(r["G_over_E"], 6)) for r in map(json.loads, open(args.out))}
    for gf in (float(v) for v in args.g_factors.split(",")):
        gf = 1.0 / 3.0 if abs(gf - 1 / 3) < 1e-6 else gf
        for m in (int(v) for v in args.elements_per_segment.split(",")):
            if (m, round(gf, 6)) in done:
                continue
            r = run_case(args.n, m, gf, args.T)
            with open(args.out, "a") as f:
                f.write(json.dumps(r) + "\n")
            print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
