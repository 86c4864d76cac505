"""Markdown table of the fault scenarios from gain directories' report.json (docs/FAULT_TOLERANCE.md).

    .venv/bin/python scripts/fault_tolerance_table.py out/ft/n4 out/ft/n6 ...

Every figure is read from report.json, which holds the figures recomputed from the final
matrices (``python -m synthesis check DIR --full`` re-derives them). Settling has the
project's three states (``sim.simulate.settling_text``): seconds, "not settled within T s" or
"unstable"; a scenario counts as slower than 5 s in the last two states too.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.simulate import settling_text  # noqa: E402


def _slow(status, ts) -> bool:
    """Slower than 5 s: a settled time above it, or not settled within the horizon, or unstable."""
    return status != "settled" or ts is None or ts > 5.0


def _settling(d) -> str:
    """The three-state settling of a report row or worst-settling dict, as the CLI prints it."""
    return settling_text(d).removesuffix(" s") if d.get("settling_status") == "settled" else settling_text(d)


def _scenario_settling(s, suffix=""):
    """(status, seconds) of a scenario row; a report written before the status keys has the time alone."""
    ts = s[f"tip_settling{suffix}_s"]
    return s.get("settling_status" + suffix, "settled" if ts is not None else "unstable"), ts


def row(d):
    r = json.loads((Path(d) / "report.json").read_text())
    ft = r["fault_tolerance"]
    sc = r["scenarios"]
    one = max((s for s in sc if s["kind"] == "dead" and s["e_factor"] == 1.0), key=lambda s: s["rho_no_reconfig"])
    ref = ft.get("tip_settling_reference_s")
    ws, ws0 = ft["worst_tip_settling"], ft["worst_tip_settling_no_reconfig"]
    for w in (ws, ws0):
        w.setdefault("settling_status", "settled")
    n_slow = sum(1 for s in sc if _slow(*_scenario_settling(s)))
    n_slow0 = sum(1 for s in sc if _slow(*_scenario_settling(s, "_no_reconfig")))
    pair = ft.get("worst_pair")
    pair0 = ft.get("worst_pair_no_reconfig")
    damping = f"{r['damping']:g}" if r["damping"] else "0"
    nominal = dict(r, settling_status=r.get("settling_status", "settled"))
    return (f"| {r['n']} | {r['rate_hz']:g} | {damping} | {one['rho_no_reconfig']:.4f} | "
            f"{ft['worst_required_no_reconfig']['rho']:.5f} ({ft['worst_required_no_reconfig']['name']}) | "
            f"**{ft['worst_required']['rho']:.5f}** ({ft['worst_required']['name']}) | "
            f"{_settling(nominal)}" + (f" / {ref:.2f}" if ref else " / -") + " | "
            f"{_settling(ws0)} ({n_slow0}) | {_settling(ws)} ({n_slow}) | "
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
