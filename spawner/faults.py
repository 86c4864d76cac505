"""A dead segment in a real run: which one to kill, and how the arm recovered (from ``run.npz``).

Used by ``scripts/fault_demo.py`` (the figure ``docs/figures/fault_tolerance.png``) and by the
graph test of the reconfiguration; the kill and the kick themselves are the spawner's
``--kill SEG@T`` and ``--kick-at T``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["worst_dead_segment", "recovery_after_kick", "RECOVERY_FRACTION"]

#: The tip is back when it stays within this fraction of the kick's peak deflection.
RECOVERY_FRACTION = 0.05


def worst_dead_segment(gains_dir) -> tuple:
    """``(segment, rho_no_reconfig, rho)`` of the single dead segment (nominal E) whose loop without
    reconfiguration has the largest spectral radius, from the set's ``report.json`` scenario table."""
    rep = json.loads((Path(gains_dir) / "report.json").read_text())
    rows = [r for r in rep.get("scenarios") or [] if r.get("kind") == "dead" and r.get("e_factor") == 1.0]
    if not rows:
        raise ValueError(f"{gains_dir}: report.json has no single-dead-segment scenarios")
    r = max(rows, key=lambda r: r["rho_no_reconfig"])
    return int(r["dead"][0]), float(r["rho_no_reconfig"]), float(r["rho"])


def recovery_after_kick(run_npz, kick_s: float, fraction: float = RECOVERY_FRACTION) -> dict:
    """How the tip answered a kick at sim time ``kick_s``.

    Returns
    -------
    dict
        ``peak_m`` (largest |w_tip| after the kick), ``recovered_after_s`` (last time |w_tip| is
        at or above ``fraction`` of the peak, minus ``kick_s``; None if that is the end of the
        run: not recovered within it), ``horizon_s`` (run time after the kick).
    """
    z = np.load(run_npz)
    t, w = z["t"], z["x"][:, z["u"].shape[1] - 1]
    after = np.nonzero(t >= kick_s - 1e-9)[0]
    if after.size == 0:
        return {"peak_m": None, "recovered_after_s": None, "horizon_s": 0.0}
    k = after[0]
    ww = np.abs(w[k:])
    if not np.all(np.isfinite(ww)):
        return {"peak_m": None, "recovered_after_s": None, "horizon_s": float(t[-1] - t[k])}
    peak = float(ww.max())
    above = np.nonzero(ww >= fraction * peak)[0]
    last = int(above[-1]) if above.size else 0
    rec = None if last == len(ww) - 1 else float(t[k + last] - t[k])
    return {"peak_m": peak, "recovered_after_s": rec, "horizon_s": float(t[-1] - t[k])}
