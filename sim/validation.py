"""Validation report of the beam model: Fig. 2 of the paper and the frequency table.

Three comparisons, all against exact solutions computed in :mod:`sim.modes`:

* Fig. 2 (analytical vs numerical vs error, T = 20 s, N = 40) for both stencils
  (``bc = "paper"`` and ``bc = "clamped"``) against the exact cantilever response
  to the initial condition (14), a modal series with a stated truncation error;
* Fig. 2 as printed: the paper's eq. (15) against the paper's matrix;
* the first natural frequencies for N = 10 ... 160 against the exact cantilever
  roots, with the observed convergence order ``p = log2(e_N / e_2N)``.

:func:`write_report` writes PNG figures, ``summary.json`` and ``summary.md`` into a
directory atomically (a sibling temporary directory, then a rename).
"""

from __future__ import annotations

import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from common.outputs import check_dir_target
from sim.beam import natural_frequencies, node_positions
from common.atomic import atomic_dir
from common.errors import ParameterError
from sim.modes import (cantilever_bc_residuals, cantilever_frequencies, paper_discrete_frequencies,
                       paper_eq15, paper_eq15_shape, paper_ic_solution, pinned_sliding_bc_residuals,
                       pinned_sliding_frequencies, project_initial_shape, static_load_shape)
from sim.params import BC_CHOICES, BeamParams, ModelSpec
from sim.simulate import (DEFAULT_DT, DEFAULT_T, max_relative_difference, simulate, simulate_ivp,
                          tip_settling_time)

__all__ = ["TABLE_NS", "frequency_table", "observed_orders", "fig2_data", "eq15_data",
           "ivp_cross_check", "validation_summary", "format_frequency_table", "write_report",
           "EXACT_MODES", "compatible_ic_convergence"]

#: Segment counts of the frequency table.
TABLE_NS = (10, 20, 40, 80, 160)
#: Modes of the exact series used for Fig. 2 (max-norm truncation estimate 6/(pi K) = 4.8e-4 m).
EXACT_MODES = 4000


def observed_orders(errors: np.ndarray) -> np.ndarray:
    """``log2(|e_i| / |e_i+1|)`` down the rows of an error table for doubling N, shape (rows-1, cols)."""
    e = np.abs(np.asarray(errors, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log2(e[:-1] / e[1:])


def frequency_table(params: BeamParams, ns=TABLE_NS, n_modes: int = 5) -> dict:
    """First ``n_modes`` natural frequencies of both stencils vs the exact cantilever.

    Returns
    -------
    dict
        ``exact`` (rad/s, list), ``ns``, and per bc: ``omega`` (rad/s, len(ns) x n_modes),
        ``rel_error`` (omega/exact - 1), ``order`` (observed order between consecutive N).
        For ``paper`` also ``rel_error_vs_pinned_sliding`` (length L + h/2) and its order, and
        ``max_dev_closed_form`` (the closed-form eigenvalues of A_h, rad/s).
    """
    ns = [int(n) for n in ns]
    exact = cantilever_frequencies(params, n_modes)
    out = {"ns": ns, "n_modes": n_modes, "exact": exact.tolist(), "reference": "cantilever, roots of "
           "cos(bL)cosh(bL) = -1 computed by sim.modes.cantilever_roots; omega = b beta^2"}
    for bc in BC_CHOICES:
        om = np.array([natural_frequencies(ModelSpec(params=params, n=n, bc=bc))[:n_modes] for n in ns])
        rel = om / exact - 1.0
        d = {"omega": om.tolist(), "rel_error": rel.tolist(), "order": observed_orders(rel).tolist()}
        if bc == "paper":
            ps = np.array([pinned_sliding_frequencies(params, n_modes, length=params.L * (1 + 0.5 / n))
                           for n in ns])
            rel_ps = om / ps - 1.0
            d["rel_error_vs_pinned_sliding"] = rel_ps.tolist()
            d["order_vs_pinned_sliding"] = observed_orders(rel_ps).tolist()
            d["max_dev_closed_form"] = float(max(
                np.max(np.abs(natural_frequencies(ModelSpec(params=params, n=n))
                              - paper_discrete_frequencies(ModelSpec(params=params, n=n)))) for n in ns))
        out[bc] = d
    return out


def _error_metrics(t, err, tip_idx=-1, early=5.0):
    err = np.asarray(err)
    first = t <= early + 1e-12
    return {"max_abs_error_m": float(np.max(np.abs(err))),
            "max_abs_tip_error_m": float(np.max(np.abs(err[:, tip_idx]))),
            "rms_error_m": float(np.sqrt(np.mean(err ** 2))),
            f"max_abs_error_first_{early:g}s_m": float(np.max(np.abs(err[first])))}


def fig2_data(spec: ModelSpec, T: float = DEFAULT_T, dt: float = DEFAULT_DT,
              n_modes: int = EXACT_MODES) -> dict:
    """Exact cantilever vs the semi-discrete model for the initial condition (14).

    Returns
    -------
    dict
        ``t`` (s, shape (K,)), ``x`` (m, shape (N,)), ``exact``, ``numerical``, ``error``
        (m, shape (K, N); error = numerical - exact), ``metrics``, ``truncation``.
    """
    if spec.damping != 0.0:
        raise ParameterError("damping", spec.damping,
                             "the exact reference is the undamped cantilever; validate with damping 0")
    traj = simulate(spec, dt=dt, T=T)
    x = node_positions(spec)
    ms = paper_ic_solution(spec.params, n_modes)
    exact = ms.evaluate(x, traj.t)
    num = traj.x[:, :spec.n]
    err = num - exact
    return {"t": traj.t, "x": x, "exact": exact, "numerical": num, "error": err,
            "metrics": _error_metrics(traj.t, err),
            "tip_settling_s": {"numerical": tip_settling_time(traj.t, num[:, -1]),
                               "exact": tip_settling_time(traj.t, exact[:, -1])},
            "truncation": {"n_modes": ms.n_modes, "l2_error_bound_m": ms.l2_truncation_error(),
                           "sup_error_estimate_m": ms.sup_truncation_estimate()}}


def eq15_data(spec: ModelSpec, T: float = DEFAULT_T, dt: float = DEFAULT_DT) -> dict:
    """Fig. 2 as printed: eq. (15) vs the paper's matrix, same layout as :func:`fig2_data`."""
    spec = spec.replace(bc="paper", damping=0.0)
    traj = simulate(spec, dt=dt, T=T)
    x = node_positions(spec)
    ref = paper_eq15(x, traj.t, spec.params)
    num = traj.x[:, :spec.n]
    return {"t": traj.t, "x": x, "exact": ref, "numerical": num, "error": num - ref,
            "metrics": _error_metrics(traj.t, num - ref)}


def compatible_ic_convergence(params: BeamParams, ns=TABLE_NS, T: float = DEFAULT_T, dt: float = 0.05,
                              n_modes: int = 60) -> dict:
    """Max displacement error vs the exact cantilever for a compatible initial shape, per N and bc.

    The shape is :func:`sim.modes.static_load_shape` (unit tip deflection, zero velocity), which
    meets the cantilever conditions, so the error measures the stencil alone. Errors are the
    max over nodes and the samples ``t = 0, dt, ..., T``.

    Returns
    -------
    dict
        ``ns``, ``n_modes``, ``truncation`` (l2 bound, sup estimate, m) and per bc
        ``max_abs_error_m`` (list over ns) and ``order``.
    """
    L = params.L
    ms = project_initial_shape(lambda x: static_load_shape(x, L), params, n_modes, df0=0.0)
    out = {"ns": [int(n) for n in ns], "n_modes": n_modes, "T_s": T, "dt_s": dt,
           "shape": "static uniform-load deflection x^2 (6L^2 - 4Lx + x^2) / (3 L^4)",
           "truncation": {"l2_error_bound_m": ms.l2_truncation_error(),
                          "sup_error_estimate_m": ms.sup_truncation_estimate()}}
    for bc in BC_CHOICES:
        errs = []
        for n in ns:
            spec = ModelSpec(params=params, n=int(n), bc=bc)
            x = node_positions(spec)
            traj = simulate(spec, dt=dt, T=T, x0=np.concatenate([static_load_shape(x, L), np.zeros(spec.n)]))
            errs.append(float(np.max(np.abs(traj.x[:, :spec.n] - ms.evaluate(x, traj.t)))))
        out[bc] = {"max_abs_error_m": errs, "order": observed_orders(np.array(errs)[:, None])[:, 0].tolist()}
    return out


def ivp_cross_check(params: BeamParams, n: int = 10, T: float = DEFAULT_T, dt: float = DEFAULT_DT) -> dict:
    """ZOH vs ``solve_ivp`` (DOP853, rtol 1e-12): open loop and a tridiagonal velocity feedback.

    Returns
    -------
    dict
        Max relative differences (:func:`sim.simulate.max_relative_difference`) per case and bc.
    """
    out = {"n": n, "T": T, "dt": dt, "rtol": 1e-12, "atol": 1e-14, "method": "DOP853"}
    eye = np.eye(n)
    K = np.hstack([-0.5 * eye, -(eye - 0.2 * (np.eye(n, k=1) + np.eye(n, k=-1)))])
    for bc in BC_CHOICES:
        spec = ModelSpec(params=params, n=n, bc=bc)
        out[f"{bc}_open_loop"] = max_relative_difference(simulate_ivp(spec, T=T, dt=dt), simulate(spec, T=T, dt=dt))
        out[f"{bc}_closed_loop"] = max_relative_difference(simulate_ivp(spec, K, T=T, dt=dt),
                                                           simulate(spec, K, T=T, dt=dt))
    return out


def validation_summary(spec: ModelSpec, T: float = DEFAULT_T, dt: float = DEFAULT_DT,
                       n_modes: int = EXACT_MODES, ns=TABLE_NS):
    """Compute everything of the report. Returns ``(summary, arrays)``: JSON-ready dict and plot data."""
    t0 = time.perf_counter()
    if spec.damping != 0.0:
        raise ParameterError("damping", spec.damping,
                             "the exact reference is the undamped cantilever; validate with damping 0")
    p = spec.params
    figs = {bc: fig2_data(spec.replace(bc=bc), T, dt, n_modes) for bc in BC_CHOICES}
    e15 = eq15_data(spec, T, dt)
    L = p.L
    summary = {
        "format_version": 1,
        "params_si": p.to_dict(),
        "b_m2_per_s": p.b,
        "n": spec.n, "T_s": T, "dt_s": dt,
        "model_hash": {bc: spec.replace(bc=bc).hash for bc in BC_CHOICES},
        "frequency_table": frequency_table(p, ns),
        "fig2_vs_exact_cantilever": {bc: {k: figs[bc][k] for k in ("metrics", "tip_settling_s", "truncation")}
                                     for bc in BC_CHOICES},
        "fig2_as_printed_eq15_vs_paper_matrix": e15["metrics"],
        "compatible_ic_convergence": compatible_ic_convergence(p, ns, T),
        "eq15": {
            "omega_rad_s": 9 * math.pi ** 2 * p.b / (4 * L ** 2),
            "cantilever_bc_residuals": cantilever_bc_residuals(lambda x, d: paper_eq15_shape(x, L, d), L),
            "pinned_sliding_bc_residuals": pinned_sliding_bc_residuals(lambda x, d: paper_eq15_shape(x, L, d), L),
            "pinned_sliding_mode_2_omega_rad_s": float(pinned_sliding_frequencies(p, 2)[1]),
        },
        "ivp_cross_check": ivp_cross_check(p, n=10, T=T, dt=dt),
        "versions": {"python": platform.python_version(), "numpy": np.__version__,
                     "scipy": __import__("scipy").__version__},
    }
    summary["wall_time_s"] = time.perf_counter() - t0
    return summary, {"fig2": figs, "eq15": e15}


def format_frequency_table(table: dict) -> str:
    """Markdown tables of the natural frequencies (rad/s, relative error) and observed orders."""
    ns, k = table["ns"], table["n_modes"]
    head = "| N | " + " | ".join(f"omega_{i + 1} (rad/s)" for i in range(k)) + " |\n"
    rule = "|---|" + "---|" * k + "\n"
    lines = []
    names = {"paper": "`bc=paper` (eq. 5 as printed)", "clamped": "`bc=clamped` (correct cantilever stencil)"}
    for bc in BC_CHOICES:
        d = table[bc]
        s = f"{names[bc]} vs the exact cantilever; in brackets omega/omega_exact - 1\n\n" + head + rule
        s += "| exact | " + " | ".join(f"{w:.6f}" for w in table["exact"]) + " |\n"
        for i, n in enumerate(ns):
            cells = (f"{w:.6f} ({e:+.2e})" for w, e in zip(d["omega"][i], d["rel_error"][i]))
            s += f"| {n} | " + " | ".join(cells) + " |\n"
        for i in range(len(ns) - 1):
            s += f"| order {ns[i]}->{ns[i + 1]} | " + " | ".join(f"{o:.3f}" for o in d["order"][i]) + " |\n"
        if bc == "paper":
            s += ("\nSame `bc=paper` frequencies against the pinned-sliding beam of length L + h/2 "
                  "(its continuum limit): observed order\n\n" + "| pair | " +
                  " | ".join(f"mode {i + 1}" for i in range(k)) + " |\n" + rule)
            for i in range(len(ns) - 1):
                s += (f"| {ns[i]}->{ns[i + 1]} | "
                      + " | ".join(f"{o:.3f}" for o in d["order_vs_pinned_sliding"][i]) + " |\n")
        lines.append(s)
    return "\n".join(lines)


def _summary_md(summary: dict) -> str:
    fv = summary["fig2_vs_exact_cantilever"]
    e15 = summary["eq15"]
    tr = fv["clamped"]["truncation"]
    ivp = summary["ivp_cross_check"]
    md = [f"# Beam model validation (N = {summary['n']}, T = {summary['T_s']:g} s, dt = {summary['dt_s']:g} s)\n",
          f"b = sqrt(E I / (rho A_c)) = {summary['b_m2_per_s']:.6g} m^2/s.\n",
          "## Natural frequencies\n", format_frequency_table(summary["frequency_table"]),
          "## Fig. 2: exact cantilever vs the semi-discrete models, initial condition (14)\n",
          f"Exact solution: modal series with {tr['n_modes']} modes (RMS truncation error <= "
          f"{tr['l2_error_bound_m']:.1e} m for all t by Parseval, max-norm estimate "
          f"{tr['sup_error_estimate_m']:.1e} m).\n",
          "| model | max abs error (m) | max tip error (m) | RMS error (m) | max abs error, t <= 5 s (m) "
          "| tip settling (s) |",
          "|---|---|---|---|---|---|"]
    for bc, d in fv.items():
        m = d["metrics"]
        md.append(f"| `bc={bc}` | {m['max_abs_error_m']:.3g} | {m['max_abs_tip_error_m']:.3g} | "
                  f"{m['rms_error_m']:.3g} | {m['max_abs_error_first_5s_m']:.3g} | "
                  f"{d['tip_settling_s']['numerical']:.2f} |")
    m = summary["fig2_as_printed_eq15_vs_paper_matrix"]
    md.append(f"| eq. (15) vs `bc=paper` (Fig. 2 as printed) | {m['max_abs_error_m']:.3g} | "
              f"{m['max_abs_tip_error_m']:.3g} | {m['rms_error_m']:.3g} | {m['max_abs_error_first_5s_m']:.3g} | - |")
    md.append(f"\nExact cantilever tip settling time (undamped): {fv['clamped']['tip_settling_s']['exact']:.2f} s.\n")
    cc = summary["compatible_ic_convergence"]
    md.append("## Displacement convergence with a compatible initial shape\n")
    md.append(f"Initial shape: {cc['shape']} (meets the cantilever conditions), zero velocity; max over nodes "
              f"and t in [0, {cc['T_s']:g}] s of |numerical - exact| (exact: {cc['n_modes']} modes, max-norm "
              f"truncation estimate {cc['truncation']['sup_error_estimate_m']:.1e} m).\n")
    md.append("| N | " + " | ".join(f"`bc={bc}` error (m)" for bc in BC_CHOICES) + " | "
              + " | ".join(f"`bc={bc}` order" for bc in BC_CHOICES) + " |")
    md.append("|---|" + "---|" * (2 * len(BC_CHOICES)))
    for i, n in enumerate(cc["ns"]):
        orders = [f"{cc[bc]['order'][i - 1]:.2f}" if i else "" for bc in BC_CHOICES]
        md.append(f"| {n} | " + " | ".join(f"{cc[bc]['max_abs_error_m'][i]:.3e}" for bc in BC_CHOICES)
                  + " | " + " | ".join(orders) + " |")
    md.append("")
    md.append("## Eq. (15)\n")
    md.append(f"omega = 9 pi^2 b / 4 L^2 = {e15['omega_rad_s']:.6f} rad/s "
              f"(= pinned-sliding mode 2, {e15['pinned_sliding_mode_2_omega_rad_s']:.6f} rad/s).\n")
    md.append("| cantilever condition (2) | value of eq. (15) | pinned-sliding condition | value of eq. (15) |\n"
              "|---|---|---|---|")
    for (a, va), (b, vb) in zip(e15["cantilever_bc_residuals"].items(), e15["pinned_sliding_bc_residuals"].items()):
        md.append(f"| {a} = 0 | {va:.3g} | {b} = 0 | {vb:.3g} |")
    md.append(f"\n## ZOH vs solve_ivp (N = {ivp['n']}, DOP853, rtol {ivp['rtol']:g})\n")
    for k, v in ivp.items():
        if k.endswith("_loop"):
            md.append(f"- {k}: max relative difference {v:.2e}")
    md.append("")
    return "\n".join(md)


def _field_image(ax, t, x, Z, title, vlim, cmap="RdBu_r"):
    im = ax.pcolormesh(t, x, Z.T, shading="nearest", cmap=cmap, vmin=-vlim, vmax=vlim, rasterized=True)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("x (m)")
    return im


def _plot_fig2(d, title, path):
    import matplotlib  # matplotlib: loaded only to draw the figures
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: after the backend is chosen

    fig, axs = plt.subplots(2, 2, figsize=(10, 6.5))
    fig.subplots_adjust(left=0.07, right=0.97, bottom=0.08, top=0.9, wspace=0.25, hspace=0.35)
    vlim = float(max(np.max(np.abs(d["exact"])), np.max(np.abs(d["numerical"]))))
    im = _field_image(axs[0, 0], d["t"], d["x"], d["exact"], "(a) analytical w(x, t) (m)", vlim)
    fig.colorbar(im, ax=axs[0, 0])
    im = _field_image(axs[0, 1], d["t"], d["x"], d["numerical"], "(b) numerical w(x_j, t) (m)", vlim)
    fig.colorbar(im, ax=axs[0, 1])
    elim = float(np.max(np.abs(d["error"]))) or 1.0
    im = _field_image(axs[1, 0], d["t"], d["x"], d["error"], "(c) error numerical - analytical (m)", elim)
    fig.colorbar(im, ax=axs[1, 0])
    ax = axs[1, 1]
    ax.plot(d["t"], d["exact"][:, -1], label="analytical", lw=1.2)
    ax.plot(d["t"], d["numerical"][:, -1], "--", label="numerical", lw=1.2)
    ax.plot(d["t"], d["error"][:, -1], label="error", lw=0.9)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("w(L, t) (m)")
    ax.set_title("tip", fontsize=9)
    ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_frequencies(table, path):
    import matplotlib  # matplotlib: loaded only to draw the figures
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: after the backend is chosen

    ns = np.array(table["ns"])
    fig, axs = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.12, top=0.9, wspace=0.08)
    for ax, bc in zip(axs, BC_CHOICES):
        rel = np.abs(np.array(table[bc]["rel_error"]))
        for k in range(rel.shape[1]):
            ax.loglog(ns, rel[:, k], "o-", label=f"mode {k + 1}")
        ax.loglog(ns, rel[0, 0] * (ns[0] / ns) ** 2, "k:", label="slope -2")
        ax.set_xlabel("N")
        ax.set_title(f"bc={bc}: |omega_k / omega_k,exact - 1|", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axs[0].set_ylabel("relative error vs exact cantilever")
    axs[1].legend(fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)


#: The tool named in the report directory's output marker (``common.outputs``).
REPORT_TOOL = "python -m sim validate"


def _atomic_dir(out, overwrite=False):
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParameterError("out", str(out), "exists and is not a directory")
    check_dir_target(out, REPORT_TOOL, overwrite=overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    return atomic_dir(out, tool=REPORT_TOOL)


def write_report(out, spec: ModelSpec, T: float = DEFAULT_T, dt: float = DEFAULT_DT,
                 n_modes: int = EXACT_MODES, ns=TABLE_NS, command: str | None = None,
                 overwrite: bool = False) -> dict:
    """Compute the validation report and write it into directory ``out`` (replaced atomically).

    Files: ``fig2_paper.png``, ``fig2_clamped.png`` (vs the exact cantilever),
    ``fig2_as_printed.png`` (eq. 15 vs the paper's matrix), ``frequencies.png``,
    ``summary.json``, ``summary.md``.

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParameterError("out", str(out), "exists and is not a directory")
    check_dir_target(out, REPORT_TOOL, overwrite=overwrite)
    summary, arrays = validation_summary(spec, T, dt, n_modes, ns)
    if command:
        summary["command"] = command
    with _atomic_dir(out, overwrite) as tmp:
        for bc in BC_CHOICES:
            _plot_fig2(arrays["fig2"][bc], f"Fig. 2, bc={bc} (N={spec.n}) vs the exact cantilever, "
                       f"initial condition (14)", tmp / f"fig2_{bc}.png")
        _plot_fig2(arrays["eq15"], f"Fig. 2 as printed: eq. (15) vs the paper's matrix (N={spec.n})",
                   tmp / "fig2_as_printed.png")
        _plot_frequencies(summary["frequency_table"], tmp / "frequencies.png")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        (tmp / "summary.md").write_text(_summary_md(summary))
    return summary
