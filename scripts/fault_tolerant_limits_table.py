"""Markdown table of scripts/bench/results/fault_tolerant_limits.jsonl (docs/FAULT_TOLERANCE.md).

    python3 scripts/fault_tolerant_limits_table.py scripts/bench/results/fault_tolerant_limits.jsonl
"""
import json
import sys
import collections
rows = [json.loads(line) for f in sys.argv[1:] for line in open(f) if line.strip()]
by = collections.defaultdict(list)
for r in rows:
    by[r["n"]].append(r)
print("| N | 100 Hz | 200 Hz | 400 Hz | 800 Hz | 100 Hz, damping 1e-4 s | 1e-3 s | 1e-2 s | smallest rate / damping |")
print("|---:|---|---|---|---|---|---|---|---|")
for n in sorted(by):
    cell = {}
    for r in by[n]:
        key = ("d", r["damping"]) if r["damping"] else ("r", r["rate_hz"])
        if "error" in r:
            cell[key] = "error"
        else:
            rho = ("**%.5f**" if r["feasible"] else "%.5f (no)") % r["worst_rho"]
            cell[key] = rho + f" ({r['design_wall_time_s']:.0f} s)"
    rates = [cell.get(("r", f), "-") for f in (100.0, 200.0, 400.0, 800.0)]
    damps = [cell.get(("d", t), "-") for t in (1e-4, 1e-3, 1e-2)]
    fr = [f for f in (100.0, 200.0, 400.0, 800.0)
          if any(r["feasible"] and not r["damping"] and r["rate_hz"] == f for r in by[n])]
    fd = [t for t in (1e-4, 1e-3, 1e-2)
          if any(r["feasible"] and r["damping"] == t and r["rate_hz"] == 100.0 for r in by[n])]
    if fr and fr[0] == 100.0:
        s = "100 Hz, no damping needed"
    else:
        s = (f"{fr[0]:g} Hz" if fr else "none on the grid") + " / " + (f"{fd[0]:g} s" if fd else "none on the grid")
    print(f"| {n} | " + " | ".join(rates) + " | " + " | ".join(damps) + f" | {s} |")
