"""Markdown table of the fault scenarios from gain directories' report.json (docs/FAULT_TOLERANCE.md).

    .venv/bin/python scripts/fault_tolerance_table.py out/ft/n4 out/ft/n6 ...

Every figure is read from report.json, which holds the figures recomputed from the final
matrices (``python -m synthesis check DIR --full`` re-derives them).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def row(d):
    r = json.loads((Path(d) / "report.json").read_text())
    ft = r["fault_tolerance"]
    sc = r["scenarios"]
    one = max((s for s in sc if s["kind"] == "dead" and s["e_factor"] == 1.0), key=lambda s: s["rho_no_reconfig"])
    ref = ft.get("tip_settling_reference_s")
    ws, ws0 = ft["worst_tip_settling"], ft["worst_tip_settling_no_reconfig"]
    n_slow = sum(1 for s in sc if s["tip_settling_s"] > 5.0)
    n_slow0 = sum(1 for s in sc if s["tip_settling_no_reconfig_s"] > 5.0)
    pair = ft.get("worst_pair")
    pair0 = ft.get("worst_pair_no_reconfig")
    damping = f"{r['damping']:g}" if r["damping"] else "0"
    return (f"| {r['n']} | {r['rate_hz']:g} | {damping} | {one['rho_no_reconfig']:.4f} | "
            f"{ft['worst_required_no_reconfig']['rho']:.5f} ({ft['worst_required_no_reconfig']['name']}) | "
            f"**{ft['worst_required']['rho']:.5f}** ({ft['worst_required']['name']}) | "
            f"{r['tip_settling_s']:.2f}" + (f" / {ref:.2f}" if ref else " / -") + " | "
            f"{ws0['tip_settling_s']:.2f} ({n_slow0}) | {ws['tip_settling_s']:.2f} ({n_slow}) | "
            + (f"{pair0['rho']:.4f} / {pair['rho']:.4f}" if pair else "-") + " | "
            f"{r['options'].get('settle_design_wall_time_s', float('nan')):.1f} + "
            f"{r['options']['fault_tolerant']['wall_time_s']:.1f} | {r['wall_time_s']:.1f} |")


HEADER = ("| N | rate (Hz) | damping (s) | worst one dead, E x1, before | worst required, before | "
          "worst required, after | nominal settling / reference (s) | worst post-failure settling before "
          "(scenarios > 5 s) | after (> 5 s) | worst pair before / after | design s (settle + fallback) | "
          "CLI wall s |\n|---:|---:|---:|---:|---|---|---:|---:|---:|---:|---:|---:|")

if __name__ == "__main__":
    print(HEADER)
    for d in sys.argv[1:]:
        print(row(d))
