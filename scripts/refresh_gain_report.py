#!/usr/bin/env python3
"""Rewrite a gain directory's report.json and figures in the current format, from its own K.npz.

    python scripts/refresh_gain_report.py ros2_ws/src/soft_arm/config/gains_n40

For a shipped set whose design the current code would not reproduce bit for bit: K.npz and the
YAMLs stay as they are (written again from the same matrices, bit for bit); every figure of the
report is recomputed from K (as ``python -m synthesis`` does after a design), the labelled radii
added, and the recorded search history converted to the named fields: the old ``gamma_certified``
of a settle entry held J / J(start), now ``settling_cost_ratio`` (the absolute J was not recorded).
``converged`` follows from the recorded iterations: a start that ran to ``maxiter`` stopped at the
limit. The report keeps its design ``command`` and gains ``refreshed_by``.

Kept (not a one-off): it is the command that made the shipped N = 40 report and figures
(``ros2_ws/src/soft_arm/config/README_gains.md`` names it; the report's ``refreshed_by`` records
it), and the way to bring them to a new report format again.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.params import BeamParams, ModelSpec  # noqa: E402
from synthesis.result import DesignResult, HistoryEntry  # noqa: E402


def convert_history(old: list, maxiter: int) -> tuple:
    """(entries, converged, message) from a report's history in the earlier format."""
    entries, counts = [], {}
    for h in old:
        m = re.fullmatch(r"(.+)-start(\d+)", str(h.get("step", "")))
        start = int(m.group(2)) if m else None
        kw = {}
        if m and m.group(1) == "settle-cost":
            if "settling_cost_ratio" in h or "settling_cost" in h:
                kw = {k: h[k] for k in ("settling_cost", "settling_cost_ratio") if k in h}
            else:
                kw = {"settling_cost_ratio": h.get("gamma_certified", math.nan)}
        else:
            kw = {k: h[k] for k in ("gamma_lmi", "gamma_certified", "gamma_search") if k in h}
        entries.append(HistoryEntry(int(h["iteration"]), str(h["step"]), wall_time_s=float(h["wall_time_s"]),
                                    start=start, **kw))
        if start is not None:
            counts[start] = max(counts.get(start, 0), int(h["iteration"]))
    parts, ok = [], bool(counts)
    for st in sorted(counts):
        if counts[st] >= maxiter:
            ok = False
            parts.append(f"start {st}: STOP: TOTAL NO. OF ITERATIONS REACHED LIMIT after {counts[st]} iterations")
        else:
            ok = False          # stopped before the limit, but by which test was not recorded
            parts.append(f"start {st}: stopped after {counts[st]} iterations (the optimiser's message was not "
                         "recorded in this set)")
    return entries, ok, "; ".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", help="gain directory")
    a = ap.parse_args(argv)
    from synthesis.evaluation import evaluate
    from synthesis.gains import read_gain_dir, write_gain_dir
    from synthesis.lower_bound import lower_bound
    from synthesis.objective import Objective
    from synthesis.plant import paper_plant
    from synthesis.report import build_report, figure_files
    from synthesis.run import PAIRS_IN_REPORT_MAX_N, package_versions
    path = Path(a.dir)
    gs = read_gain_dir(path)
    old = gs.report
    spec = ModelSpec(params=BeamParams.from_dict(old["params"]), n=gs.n, bc=old["bc"], damping=old["damping"],
                     damping_model=old["damping_model"])
    objective = Objective.from_dict(old["objective"])
    rate = float(old["rate_hz"])
    e_range = tuple(old.get("e_range", (0.5, 2.0)))
    metrics = evaluate(spec, gs.K, objective, rate_hz=rate, fallback=gs.fallback, e_range=e_range, scenarios=True,
                       pairs=spec.n <= PAIRS_IN_REPORT_MAX_N)
    hist, converged, message = convert_history(old.get("history", []), int(old["options"].get("maxiter", 300)))
    prefix = "settle stage: " if old["method"] == "fault_tolerant" else ""
    res = DesignResult(K=gs.K, method=old["method"], gamma_certified=metrics["gamma_certified"],
                       gamma_lmi=old.get("gamma_lmi"), iterations=int(old["iterations"]), history=hist,
                       wall_time_s=float(old.get("method_wall_time_s", old["wall_time_s"])), options=old["options"],
                       converged=converged, message=prefix + message, fallback=gs.fallback)
    lb = lower_bound(objective.plant(spec), dt=objective.dt, gamma_hi=metrics["gamma_certified"])
    lb_paper = lower_bound(paper_plant(spec))
    rep = build_report(spec, res, objective, metrics, lb=lb, lb_paper=lb_paper, k_max=float(old["k_max"]),
                       rate_hz=rate, wall_time_s=float(old["wall_time_s"]),
                       versions=old.get("versions") or package_versions(), command=old.get("command"),
                       pattern=old.get("pattern", "tridiagonal"), forced=bool(old.get("forced")))
    rep["refreshed_by"] = "python scripts/refresh_gain_report.py " + str(a.dir)
    rep["refreshed_versions"] = package_versions()
    seg = gs.segments[0]
    files = figure_files(spec, res, gs.K, objective, rate)
    write_gain_dir(path, gs.K, model_hash=seg.model_hash, bc=seg.bc, rate_hz=seg.control_rate_hz, method=seg.method,
                   gamma_objective=seg.gamma_objective, gamma_paper_plant=seg.gamma_paper_plant,   # YAMLs as they were
                   report=rep, files=files, fallback=gs.fallback, k_max=float(old["k_max"]))
    print(f"{path}: report.json and figures rewritten from K.npz ({len(hist)} history entries, converged "
          f"{converged})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
