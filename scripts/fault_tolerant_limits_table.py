"""Markdown table of scripts/bench/results/fault_tolerant_limits.jsonl (docs/FAULT_TOLERANCE.md;
``scripts/make_docs.py`` writes it there and ``tests/test_docs.py`` compares it).

    python3 scripts/fault_tolerant_limits_table.py scripts/bench/results/fault_tolerant_limits.jsonl
"""
import collections
import json
import sys

RATES = (100.0, 200.0, 400.0, 800.0)
DAMPINGS = (1e-4, 1e-3, 1e-2)


def table(*paths) -> str:
    """The table of the designs in the JSON-lines files ``paths`` (a later line of the same N, rate
    and damping replaces an earlier one)."""
    by = collections.defaultdict(dict)
    for f in paths:
        for line in open(f):
            if line.strip():
                r = json.loads(line)
                by[r["n"]][(r["rate_hz"], r["damping"])] = r
    out = ["| N | 100 Hz | 200 Hz | 400 Hz | 800 Hz | 100 Hz, damping 1e-4 s | 1e-3 s | 1e-2 s | "
           "smallest rate / damping |",
           "|---:|---|---|---|---|---|---|---|---|"]
    for n in sorted(by):
        rs = list(by[n].values())
        cell = {}
        for r in rs:
            key = ("d", r["damping"]) if r["damping"] else ("r", r["rate_hz"])
            if "error" in r:
                cell[key] = "error"
            else:
                rho = ("**%.5f**" if r["feasible"] else "%.5f (no)") % r["worst_rho"]
                cell[key] = rho + f" ({r['design_wall_time_s']:.0f} s)"
        rates = [cell.get(("r", f), "-") for f in RATES]
        damps = [cell.get(("d", t), "-") for t in DAMPINGS]
        fr = [f for f in RATES if any(r["feasible"] and not r["damping"] and r["rate_hz"] == f for r in rs)]
        fd = [t for t in DAMPINGS if any(r["feasible"] and r["damping"] == t and r["rate_hz"] == 100.0 for r in rs)]
        if fr and fr[0] == 100.0:
            s = "100 Hz, no damping needed"
        else:
            s = (f"{fr[0]:g} Hz" if fr else "none on the grid") + " / " + (f"{fd[0]:g} s" if fd else "none on the grid")
        out.append(f"| {n} | " + " | ".join(rates) + " | " + " | ".join(damps) + f" | {s} |")
    return "\n".join(out)


if __name__ == "__main__":
    print(table(*sys.argv[1:]))
