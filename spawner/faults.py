"""A dead segment in a real run: which one to kill, and how the arm recovered (from ``run.npz``).

Used by ``scripts/fault_demo.py`` (the figure ``docs/figures/fault_tolerance.png``) and by the
graph test of the reconfiguration; the kill and the kick themselves are the spawner's
``--kill SEG@T`` and ``--kick-at T``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from sim.stepper import EVENT_CODES

__all__ = ["worst_dead_segment", "recovery_after_kick", "kick_recovery", "run_events", "RECOVERY_FRACTION"]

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


def kick_recovery(t, w_tip, k: int, *, end: int | None = None, unstable: bool = False,
                  fraction: float = RECOVERY_FRACTION) -> dict:
    """The tip's answer to a kick applied after step ``k``, in three states like the settling time.

    Parameters
    ----------
    t : ndarray, shape (K+1,)
        Sim time of each state, s.
    w_tip : ndarray, shape (K+1,)
        Tip deflection, m.
    k : int
        Index of the first state after the kick.
    end : int, optional
        Index one past the last state that belongs to this kick (the next kick or reset); default
        the end of the run.
    unstable : bool
        The run diverged within the window.

    Returns
    -------
    dict
        ``recovery_status``: ``"recovered"`` (``recovery_s``: time from the kick until the tip stays
        within ``fraction`` of the kick's peak |w_tip|), ``"not recovered"`` (still outside at the
        window's end; ``recovery_s`` None, ``horizon_s`` says within what) or ``"unstable"``;
        ``peak_m`` (None if unstable) and ``horizon_s``.
    """
    t = np.asarray(t, dtype=float)
    end = len(t) if end is None else end
    ww = np.abs(np.asarray(w_tip, dtype=float)[k:end])
    horizon = float(t[end - 1] - t[k]) if end > k else 0.0
    if unstable or ww.size == 0 or not np.all(np.isfinite(ww)):
        return {"recovery_status": "unstable" if unstable or ww.size else "not recovered", "recovery_s": None,
                "peak_m": None, "horizon_s": horizon}
    peak = float(ww.max())
    above = np.nonzero(ww >= fraction * peak)[0]
    last = int(above[-1]) if above.size else 0
    if last == len(ww) - 1:
        return {"recovery_status": "not recovered", "recovery_s": None, "peak_m": peak, "horizon_s": horizon}
    return {"recovery_status": "recovered", "recovery_s": float(t[k + last] - t[k]), "peak_m": peak,
            "horizon_s": horizon}


def run_events(sim_events, dt: float, t, w_tip, *, injected=(), respawned=(), outages=(), diverged=False,
               deaths=()) -> list:
    """The events of a run as named records, in sim-time order (``summary.json`` ``events``).

    Parameters
    ----------
    sim_events : array_like, shape (E, 4)
        The simulator's events (``run.npz`` ``events``: step, code of ``sim.stepper.EVENT_CODES``,
        segment, amplitude).
    dt : float
        Control period, s.
    t, w_tip : ndarray, shape (K+1,)
        The run's sim times and tip deflection.
    injected : list of dict
        The spawner's requested kills (``segment``, ``planned_s``, ``sim_time_s``).
    respawned : list of int
        Segments the spawner restarted after an unrequested death, in order.
    outages : list of dict
        :func:`spawner.summary.outages`; a respawn's ``t_s`` is when its command came back.
    diverged : bool
        The run ended diverged (a kick whose window reaches the end is then unstable).
    deaths : list of dict
        Segment processes that exited on their own (``segment``, ``exit_status``), in order; a
        death's ``t_s`` is when its command stopped coming (its outage's ``lost_at_s``).

    Returns
    -------
    list of dict
        ``kind`` (``kill``, ``death``, ``kick``, ``reset``, ``respawn``), ``t_s`` (sim time, s),
        ``segment`` (1-based, None for a reset) and per kind: kill ``requested``, ``planned_s``;
        death ``requested`` (False), ``exit_status``, ``t_basis``; kick ``amplitude_m_s``, ``step``
        and :func:`kick_recovery`'s keys; respawn ``t_basis``.
    """
    code_kind = {v: k for k, v in EVENT_CODES.items()}
    ev = np.asarray(sim_events, dtype=float).reshape(-1, 4)
    recs = []
    t = np.asarray(t, dtype=float)
    steps = [int(e[0]) for e in ev]
    for i, e in enumerate(ev):
        kind = code_kind.get(int(e[1]), f"code {int(e[1])}")
        k = int(e[0])
        if kind == "kick":
            nxt = [s for s in steps[i + 1:] if s > k]
            end = min(nxt[0], len(t)) if nxt else len(t)      # the next event's state is not this kick's
            rec = {"kind": "kick", "t_s": round(k * dt, 9), "segment": int(e[2]), "amplitude_m_s": float(e[3]),
                   "step": k}
            rec.update(kick_recovery(t, w_tip, min(k, len(t) - 1), end=end,
                                     unstable=diverged and end == len(t)))
        else:
            rec = {"kind": kind, "t_s": round(k * dt, 9), "segment": None, "step": k}
        recs.append(rec)
    for kill in injected:
        recs.append({"kind": "kill", "t_s": float(kill["sim_time_s"]), "segment": int(kill["segment"]),
                     "requested": True, "planned_s": float(kill["planned_s"])})
    lost = set()
    for death in deaths:
        seg = int(death["segment"])
        gone = [j for j, o in enumerate(outages) if o["segment"] == seg and j not in lost]
        if gone:
            lost.add(gone[0])
        recs.append({"kind": "death", "t_s": outages[gone[0]]["lost_at_s"] if gone else None, "segment": seg,
                     "requested": False, "exit_status": death["exit_status"],
                     "t_basis": "first step without its command"})
    used = set()
    for seg in respawned:
        back = [j for j, o in enumerate(outages)
                if o["segment"] == seg and j not in used and o["back_at_s"] is not None]
        t_s = None
        if back:
            used.add(back[0])
            t_s = outages[back[0]]["back_at_s"]
        recs.append({"kind": "respawn", "t_s": t_s, "segment": int(seg),
                     "t_basis": "first step with its command again"})
    return sorted(recs, key=lambda r: (r["t_s"] is None, r["t_s"] or 0.0))


def event_text(e: dict) -> str:
    """One line of the summary for one :func:`run_events` record."""
    from sim.simulate import settling_text  # scipy: loaded only where used
    at = "?" if e["t_s"] is None else f"{e['t_s']:.2f} s"
    if e["kind"] == "kill":
        how = "requested, --kill" if e.get("requested") else "unrequested"
        return f"kill of segment {e['segment']} at {at} ({how})"
    if e["kind"] == "death":
        return (f"death of segment {e['segment']} (unrequested, exit status {e['exit_status']}): no command from "
                f"{at}")
    if e["kind"] == "kick":
        st = e["recovery_status"]
        if st == "recovered":
            rec = (f"tip back within {RECOVERY_FRACTION * 100:g} % of its peak {e['peak_m']:.3g} m "
                   f"{e['recovery_s']:.2f} s after it")
        else:
            rec = settling_text({"settling_status": "not settled" if st == "not recovered" else "unstable",
                                 "horizon_s": e["horizon_s"]}).replace("settled", "recovered")
            rec = f"tip {rec}"
        return f"kick of {e['amplitude_m_s']:g} m/s on segment {e['segment']} at {at}: {rec}"
    if e["kind"] == "respawn":
        return f"respawn of segment {e['segment']}: commands again at {at}"
    return f"{e['kind']} at {at}"
