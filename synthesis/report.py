"""The synthesis report (``report.json``) and its figures (convergence, sigma_max over frequency, poles)."""

from __future__ import annotations

import io
import math

import numpy as np
from synthesis.plant import paper_plant
from synthesis.result import HISTORY_QUANTITIES
from synthesis.scenarios import loop_radii, settling_reference


__all__ = ["build_report", "figure_files", "REPORT_KEYS"]

#: Keys every report.json holds (docs/FORMATS.md), besides the extras documented there.
REPORT_KEYS = ("format_version", "n", "bc", "damping", "damping_model", "method", "weights", "gamma_certified",
               "gamma_paper_plant", "gamma_lower_bound", "gamma_lmi", "k_max", "rate_hz", "spectral_radius_zoh",
               "spectral_radius_zoh_delay", "spectral_radius_one_dead_no_fallback_rows", "tip_settling_s",
               "settling_status", "horizon_s", "max_abs_u", "max_abs_k", "wall_time_s", "iterations", "options",
               "versions", "model_hash")


def _history_fields(res) -> dict:
    """What each content field of ``history`` holds, for the fields this method's entries carry."""
    present = {k for h in res.history for k in h.to_dict()}
    out = {k: v for k, v in HISTORY_QUANTITIES.items() if k in present}
    if res.method == "fault_tolerant" and out:
        out["note"] = ("the entries are the settle stage's iterations (the nominal design); the fault-tolerant "
                       "stage after it is in options.fault_tolerant.steps")
    return out


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else (None if math.isnan(x) else x)


def build_report(spec, res, objective, metrics, *, lb, lb_paper, k_max, rate_hz, wall_time_s, versions,
                 command=None, pattern="tridiagonal", forced=False) -> dict:
    """The report dict (JSON-serialisable; every figure recomputed from the final matrices in ``metrics``).

    With ``metrics["fault_tolerance"]`` (:func:`synthesis.evaluation.fault_tolerance`) it adds
    ``e_range``, ``scenarios`` (one row per required scenario: ``rho``, ``tip_settling_s``,
    ``max_abs_u`` with the rows in force, and the same ``..._no_reconfig``), ``pairs`` (two dead
    segments, spectral radii, or None where not computed) and ``fault_tolerance`` (the worst
    rows, ``required_ok``, the nominal settling against the reference).
    """
    ft = metrics.get("fault_tolerance")
    rep = {
        "format_version": 2 if res.fallback is not None else 1,
        "n": spec.n,
        "bc": spec.bc,
        "damping": spec.damping,
        "damping_model": spec.damping_model,
        "params": spec.params.to_dict(),
        "method": res.method,
        "weights": objective.to_dict()["weights"] or "paper",
        "objective": objective.to_dict(),
        "pattern": pattern,
        "gamma_certified": metrics["gamma_certified"],
        "gamma_certified_slycot": metrics["gamma_certified_slycot"],
        "gamma_paper_plant": metrics["gamma_paper_plant"],
        "gamma_paper_plant_slycot": metrics["gamma_paper_plant_slycot"],
        "gamma_lower_bound": lb.gamma,
        "gamma_lower_bound_method": lb.method,
        "gamma_lower_bound_achieved": _num(lb.gamma_achieved),
        "gamma_paper_plant_lower_bound": lb_paper.gamma,
        "gamma_lmi": _num(res.gamma_lmi),
        "k_max": float(k_max),
        "rate_hz": float(rate_hz),
        "spectral_radius_zoh": metrics["spectral_radius_zoh"],
        "spectral_radius_zoh_delay": metrics["spectral_radius_zoh_delay"],
        "spectral_radius_one_dead_no_fallback_rows": metrics["spectral_radius_one_dead_no_fallback_rows"],
        "one_dead_no_fallback_rows_worst_segment": metrics["one_dead_no_fallback_rows_worst_segment"],
        # The same two figures under their former names, kept for one release (CHANGELOG.md).
        "spectral_radius_one_dead": metrics["spectral_radius_one_dead_no_fallback_rows"],
        "one_dead_worst_segment": metrics["one_dead_no_fallback_rows_worst_segment"],
        "tip_settling_s": metrics["tip_settling_s"],
        "settling_status": metrics["settling_status"],
        "horizon_s": metrics["horizon_s"],
        "max_abs_u": metrics["max_abs_u"],
        "max_abs_k": metrics["max_abs_k"],
        "wall_time_s": float(wall_time_s),
        "method_wall_time_s": float(res.wall_time_s),
        "iterations": int(res.iterations),
        "converged": bool(res.converged),
        "message": res.message,
        "forced": bool(forced or metrics["spectral_radius_zoh"] >= 1.0),
        "options": res.options,
        "history": [h.to_dict() for h in res.history],
        "history_fields": _history_fields(res),
        "versions": versions,
        "model_hash": spec.hash,
        "command": command,
    }
    if ft is not None:
        rep.update(_fault_tolerance_entries(spec, res, metrics, ft, rate_hz))
    return rep


def _fault_tolerance_entries(spec, res, metrics, ft, rate_hz) -> dict:
    """The report's ``e_range``, ``scenarios``, ``pairs``, ``fault_tolerance`` summary and ``radii``."""
    ref = settling_reference(spec, rate_hz)
    rep = {"e_range": ft["e_range"]}
    rep["scenarios"] = ft["scenarios"]
    rep["pairs"] = ft.get("pairs")
    summary = {k: v for k, v in ft.items() if k not in ("scenarios", "pairs")}
    summary["fallback_rows"] = res.fallback is not None
    summary["tip_settling_reference_s"] = ref
    ts = metrics["tip_settling_s"]
    summary["tip_settling_vs_reference"] = (None if ref is None or ts is None else ts / ref)
    rep["fault_tolerance"] = summary
    rep["radii"] = loop_radii(ft["scenarios"], rho_zoh=metrics["spectral_radius_zoh"],
                              rho_delay=metrics["spectral_radius_zoh_delay"],
                              rho_one_dead=metrics["spectral_radius_one_dead_no_fallback_rows"],
                              one_dead_segment=metrics["one_dead_no_fallback_rows_worst_segment"],
                              fallback_rows=res.fallback is not None)
    return rep


def _png(fig) -> bytes:
    b = io.BytesIO()
    fig.savefig(b, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt  # matplotlib: loaded only to draw the report's figures
    plt.close(fig)
    return b.getvalue()


def _convergence(ax, spec, res, K, objective, rate_hz):
    """Draw the convergence figure: each start's curve of the quantity its history holds, the
    final design's value of that quantity, and the final certified gamma in the title."""
    h = [e.to_dict() for e in res.history]
    final_gamma = objective.gamma(spec, K)
    if any("settling_cost" in e for e in h):
        key, ylabel = "settling_cost", "settling cost J of the iterate (ZOH loop, eq. (14))"
        what = "settle design's search: time-weighted settling cost J (not a gamma)"
        from synthesis.nonsmooth import GainMap  # scipy: importing synthesis.report stays numpy-only
        from synthesis.sampled import SettlingObjective  # scipy: importing synthesis.report stays numpy-only
        final = SettlingObjective(spec, 1.0 / rate_hz, GainMap(spec.n)).certify(GainMap(spec.n).theta(K))
        final_label = f"J of the final K = {final:.4g}"
        ax.set_yscale("log")
    elif any("settling_cost_ratio" in e for e in h):
        key, ylabel = "settling_cost_ratio", "J of the iterate / J of its start"
        what = "settle design's search: settling cost J / J(start), each start on its own scale (not a gamma)"
        final, final_label = None, ""
        ax.set_yscale("log")
    elif any("gamma_search" in e for e in h):
        key, ylabel = "gamma_search", "H-inf norm of the iterate's objective"
        what = "H-inf norm of the objective plant of each iterate (search norm)"
        final, final_label = final_gamma, f"certified gamma of the final K = {final_gamma:.6g}"
    else:
        key, ylabel = "gamma_certified", "gamma"
        what = "certified H-inf norm of each half-step's K (and its LMI bound)"
        final, final_label = final_gamma, f"certified gamma of the final K = {final_gamma:.6g}"
    starts = sorted({e.get("start") for e in h if key in e}, key=lambda v: -1 if v is None else v)
    for st in starts:
        pts = [(e["iteration"], e[key]) for e in h if e.get("start") == st and key in e]
        if key == "gamma_certified":
            pts = list(enumerate(e[key] for e in h if key in e))
        x = np.array([p[0] for p in pts], dtype=float)
        y = np.array([p[1] for p in pts], dtype=float)
        ok = np.isfinite(y) & (y < 1e5)
        ax.plot(x[ok], y[ok], ".-", ms=2, lw=0.8, label=(f"start {st}" if st is not None else ylabel))
    if key == "gamma_certified":
        gl = np.array([e.get("gamma_lmi", math.nan) for e in h], dtype=float)
        if np.isfinite(gl).any():
            ax.plot(np.arange(len(h))[np.isfinite(gl)], gl[np.isfinite(gl)], "x", ms=4,
                    label="LMI bound of the iterate")
    if final is not None and math.isfinite(final):
        ax.axhline(final, color="k", lw=0.8, ls="--", label=final_label)
    ax.set_xlabel("iteration within its start" if starts and starts[0] is not None else "half-step, in order")
    ax.set_ylabel(ylabel, fontsize=8)
    conv = "converged" if res.converged else "not converged"
    ax.set_title(f"{res.method}: {what}\nfinal K: certified gamma_objective {final_gamma:.6g} "
                 f"({objective.describe()}); {conv}", fontsize=7)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")


def figure_files(spec, res, K, objective, rate_hz) -> dict:
    """PNG bytes: ``convergence.png``, ``sigma.png`` (sigma_max over frequency), ``poles.png``."""
    import matplotlib  # matplotlib: loaded only to draw the report's figures
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sim.simulate import zoh  # scipy: importing synthesis.report stays numpy-only
    from synthesis.hinf import sigma_max_curve  # scipy: importing synthesis.report stays numpy-only
    from synthesis.sampled import zoh_plant  # scipy: importing synthesis.report stays numpy-only
    files = {}
    # convergence: what the search minimised, per start on one scale, with the final design marked
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    _convergence(ax, spec, res, K, objective, rate_hz)
    files["convergence.png"] = _png(fig)
    # sigma_max over frequency
    plant = objective.plant(spec)
    pp = paper_plant(spec)
    dt = 1.0 / rate_hz
    w = np.logspace(-2, np.log10(math.pi / dt), 200)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    A, B1, C, D = pp.closed_loop(K)
    ax.semilogx(w, sigma_max_curve(A, B1, C, D, w), label="paper plant (8), continuous")
    if objective.weights is not None:
        if objective.dt is None:
            A, B1, C, D = plant.closed_loop(K)
            ax.semilogx(w, sigma_max_curve(A, B1, C, D, w), label="objective plant, continuous")
        else:
            Ad, B1d, B2d, C1, D11, D12 = zoh_plant(plant, objective.dt)
            ax.semilogx(w, sigma_max_curve(Ad + B2d @ K, B1d, C1 + D12 @ K, D11, w, dt=objective.dt),
                        label="objective plant, ZOH (no delay)")
    ax.set_xlabel("frequency (rad/s)")
    ax.set_ylabel("sigma_max(T_zw)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    files["sigma.png"] = _png(fig)
    # poles
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.8))
    lam = np.linalg.eigvals(pp.A + pp.B2 @ K)
    axs[0].plot(lam.real, lam.imag, "x", ms=4)
    axs[0].axvline(0, color="k", lw=0.5)
    axs[0].set_xlabel("Re (1/s)")
    axs[0].set_ylabel("Im (rad/s)")
    axs[0].set_title("continuous closed loop A + B K", fontsize=8)
    Ad, Bd = zoh(pp.A, pp.B2, dt)
    mu = np.linalg.eigvals(Ad + Bd @ K)
    t = np.linspace(0, 2 * np.pi, 400)
    axs[1].plot(np.cos(t), np.sin(t), "k", lw=0.5)
    axs[1].plot(mu.real, mu.imag, "x", ms=4)
    axs[1].set_aspect("equal")
    axs[1].set_title(f"ZOH loop at {rate_hz:g} Hz: rho = {np.abs(mu).max():.5f}", fontsize=8)
    files["poles.png"] = _png(fig)
    return files
