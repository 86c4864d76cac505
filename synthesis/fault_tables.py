"""The Markdown tables of docs/FAULT_TOLERANCE.md, from the files that hold their figures.

Two tables, each read from data and never typed in:

* "Measured: before and after" -- one row per fault-tolerant design, from its directory's
  ``report.json`` (:func:`scenario_row`, :data:`SCENARIO_HEADER`; printed by
  ``scripts/fault_tolerance_table.py DIR ...``). Every figure in ``report.json`` is recomputed
  from the final matrices (``python -m synthesis check DIR --full`` re-derives them). Settling
  has the project's three states (:func:`sim.simulate.settling_text`): seconds, "not settled
  within T s" or "unstable"; a scenario counts as slower than 5 s in the last two states too.
* "Where a design exists: rates and damping" -- from the JSON lines of
  ``scripts/bench/fault_tolerant_limits.py`` (``scripts/bench/results/fault_tolerant_limits.jsonl``,
  :func:`limits_table`); ``make docs`` writes it into the document (:func:`write_limits_table`)
  and ``tests/test_docs.py`` checks that the document shows what the data says.
"""

from __future__ import annotations

import collections
import json
import re
from pathlib import Path

from common.atomic import atomic_file
from sim.simulate import settling_text

__all__ = ["SCENARIO_HEADER", "scenario_row", "read_limits", "limits_table", "limits_block",
           "write_limits_table", "LIMITS_DATA", "LIMITS_DOC"]

ROOT = Path(__file__).resolve().parents[1]
#: The data of the limits table and the document that shows it (paths relative to the checkout).
LIMITS_DATA = "scripts/bench/results/fault_tolerant_limits.jsonl"
LIMITS_DOC = "docs/FAULT_TOLERANCE.md"

#: The rate and damping grids of ``scripts/bench/fault_tolerant_limits.py``: Hz at damping 0, s at 100 Hz.
_RATES = (100.0, 200.0, 400.0, 800.0)
_DAMPINGS = (1e-4, 1e-3, 1e-2)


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


def scenario_row(design_dir) -> str:
    """The table row of one design: ``design_dir/report.json`` as one Markdown line (:data:`SCENARIO_HEADER`)."""
    r = json.loads((Path(design_dir) / "report.json").read_text())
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


SCENARIO_HEADER = ("| N | rate (Hz) | damping (s) | worst one dead, E x1, before | worst required, before | "
                   "worst required, after | nominal settling / reference (s) | worst post-failure settling before "
                   "(scenarios > 5 s) | after (> 5 s) | worst pair before / after | design s (settle + fallback) | "
                   "CLI wall s |\n|---:|---:|---:|---:|---|---|---:|---:|---:|---:|---:|---:|")


def read_limits(*paths) -> list:
    """The records of the JSON-lines files ``paths`` (blank lines skipped), in file order."""
    return [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line.strip()]


def limits_table(rows) -> list:
    """The lines of the limits table: per N the worst required spectral radius of each design on the grid.

    A cell is the radius (bold when the design meets its target, "(no)" when not) and the design's
    wall time in brackets, "error" for a failed design, "-" where the grid did not run (each axis
    stops at the first value that meets the target); the last column is the smallest rate and
    the smallest damping with a design.
    """
    by = collections.defaultdict(list)
    for r in rows:
        by[r["n"]].append(r)
    lines = ["| N | 100 Hz | 200 Hz | 400 Hz | 800 Hz | 100 Hz, damping 1e-4 s | 1e-3 s | 1e-2 s | "
             "smallest rate / damping |",
             "|---:|---|---|---|---|---|---|---|---|"]
    for n in sorted(by):
        cell = {}
        for r in by[n]:
            key = ("d", r["damping"]) if r["damping"] else ("r", r["rate_hz"])
            if "error" in r:
                cell[key] = "error"
            else:
                rho = ("**%.5f**" if r["feasible"] else "%.5f (no)") % r["worst_rho"]
                cell[key] = rho + f" ({r['design_wall_time_s']:.0f} s)"
        rates = [cell.get(("r", f), "-") for f in _RATES]
        damps = [cell.get(("d", t), "-") for t in _DAMPINGS]
        fr = [f for f in _RATES if any(r["feasible"] and not r["damping"] and r["rate_hz"] == f for r in by[n])]
        fd = [t for t in _DAMPINGS
              if any(r["feasible"] and r["damping"] == t and r["rate_hz"] == 100.0 for r in by[n])]
        if fr and fr[0] == 100.0:
            s = "100 Hz, no damping needed"
        else:
            s = (f"{fr[0]:g} Hz" if fr else "none on the grid") + " / " + (f"{fd[0]:g} s" if fd else "none on the grid")
        lines.append(f"| {n} | " + " | ".join(rates) + " | " + " | ".join(damps) + f" | {s} |")
    return lines


#: The limits table in its document: its header line, then rows up to the first line that is not one.
_LIMITS_BLOCK = re.compile(r"^\| N \| 100 Hz \| 200 Hz \|[^\n]*\n(?:\|[^\n]*\n)*", re.M)


def limits_block(text: str):
    """The ``re.Match`` of the limits table in a document's text, or None."""
    return _LIMITS_BLOCK.search(text)


def write_limits_table(root=ROOT) -> bool:
    """Write the limits table from :data:`LIMITS_DATA` into :data:`LIMITS_DOC`; True if it changed.

    Raises ``SystemExit`` with a one-line message when the document has no such table.
    """
    doc = Path(root) / LIMITS_DOC
    text = doc.read_text()
    m = limits_block(text)
    if m is None:
        raise SystemExit(f"error: {LIMITS_DOC}: no table starting '| N | 100 Hz | 200 Hz |' to write the limits into")
    new = "\n".join(limits_table(read_limits(Path(root) / LIMITS_DATA))) + "\n"
    if m.group(0) == new:
        return False
    out = (text[:m.start()] + new + text[m.end():]).encode()
    atomic_file(doc, lambda f: f.write(out))
    return True
