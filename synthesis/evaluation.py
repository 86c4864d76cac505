"""Every figure of a gain set, recomputed from its matrices: norms, spectral radii, responses, scenarios.

:func:`evaluate` gives what the report records for K (and what ``check`` compares it with);
:func:`fault_tolerance` the scenario table of K and its fallback rows; :func:`loop_response` the tip
settling and effort of the ZOH loop from eq. (14).
"""

from __future__ import annotations

import warnings

import numpy as np

from common.errors import UnstableLoopWarning
from sim.params import W_MAX, ModelSpec
from sim.simulate import DEFAULT_T, finite_max_abs, settling, simulate
from synthesis.defaults import DEFAULT_RATE_HZ
from synthesis.hinf import closed_loop_norm
from synthesis.objective import Objective
from synthesis.plant import paper_plant
from synthesis.sampled import spectral_radii, spectral_radius_zoh
from synthesis.scenarios import (DEFAULT_E_RANGE, TARGET_RHO, ScenarioModels, pair_scenarios, parse_e_range,
                                 scenario_set, scenario_table, worst_settling)

__all__ = ["fault_tolerance", "evaluate", "loop_response"]


def fault_tolerance(spec: ModelSpec, K, fallback=None, *, rate_hz: float = DEFAULT_RATE_HZ, e_range=None,
                    responses: bool = True, pairs: bool = False, no_reconfig: bool = True) -> dict:
    """The scenario table of K (and its fallback rows), every figure recomputed from the matrices.

    Parameters
    ----------
    spec : ModelSpec
    K : ndarray, shape (N, 2N)
    fallback : dict, optional
        Fallback matrices (format 2); None: the degraded loop drops the lost terms (format 1).
    rate_hz : float
    e_range : (float, float), optional
        Young's modulus factors; default :data:`synthesis.scenarios.DEFAULT_E_RANGE`.
    responses : bool
        Simulate each required scenario (20 s from eq. (14)) for its tip settling and max |u|.
    pairs : bool
        Also every non-adjacent pair of dead segments (spectral radii only).
    no_reconfig : bool
        Also the loops without reconfiguration (``worst_required_no_reconfig``, the
        ``..._no_reconfig`` columns); False for the quick check.

    Returns
    -------
    dict
        ``e_range``, ``target_rho``, ``scenarios`` (list of rows of
        :func:`synthesis.scenarios.scenario_table`), ``worst_required`` and
        ``worst_required_no_reconfig`` (name, rho), ``required_ok`` (every required rho <=
        target with the rows in force), and with ``pairs``: ``pairs`` (rows) and
        ``worst_pair``, ``worst_pair_no_reconfig``; with ``responses`` and ``no_reconfig``:
        ``worst_tip_settling`` and ``worst_tip_settling_no_reconfig`` (name, settling_status,
        tip_settling_s, horizon_s; :func:`synthesis.scenarios.worst_settling`).
    """
    e_range = parse_e_range(DEFAULT_E_RANGE if e_range is None else e_range)
    models = ScenarioModels(spec, 1.0 / rate_hz)
    table = scenario_table(models, K, fallback, scenario_set(spec.n, e_range), responses=responses,
                         no_reconfig=no_reconfig)
    worst = max(table, key=lambda r: r["rho"])
    out = {"e_range": list(e_range), "target_rho": TARGET_RHO, "scenarios": table,
           "worst_required": {"name": worst["name"], "rho": worst["rho"]},
           "required_ok": bool(worst["rho"] <= TARGET_RHO)}
    if no_reconfig:
        worst_before = max(table, key=lambda r: r["rho_no_reconfig"])
        out["worst_required_no_reconfig"] = {"name": worst_before["name"], "rho": worst_before["rho_no_reconfig"]}
    if responses and no_reconfig:
        out["worst_tip_settling"] = worst_settling(table)
        out["worst_tip_settling_no_reconfig"] = worst_settling(table, "_no_reconfig")
    if pairs:
        pair_rows = scenario_table(models, K, fallback, pair_scenarios(spec.n), responses=False)
        pair_rows = [{k: r[k] for k in ("name", "dead", "rho", "rho_no_reconfig")} for r in pair_rows]
        out["pairs"] = pair_rows
        if pair_rows:
            pair = max(pair_rows, key=lambda r: r["rho"])
            pair_before = max(pair_rows, key=lambda r: r["rho_no_reconfig"])
            out["worst_pair"] = {"name": pair["name"], "rho": pair["rho"]}
            out["worst_pair_no_reconfig"] = {"name": pair_before["name"], "rho": pair_before["rho_no_reconfig"]}
    return out


def evaluate(spec: ModelSpec, K, objective: Objective, *, rate_hz: float = DEFAULT_RATE_HZ, fallback=None,
             e_range=None, scenarios: bool = False, pairs: bool = False) -> dict:
    """Every number the report gives for K, each recomputed from K.

    Parameters
    ----------
    fallback : dict, optional
        The fallback matrices of a format-2 set (:mod:`arm.degraded`).
    scenarios : bool
        Add ``fault_tolerance`` (:func:`fault_tolerance` with responses; ``pairs`` as given).

    Returns
    -------
    dict
        ``gamma_certified`` (objective), ``gamma_certified_slycot``, ``gamma_paper_plant``,
        ``gamma_paper_plant_slycot``, the three spectral radii, ``tip_settling_s``, ``max_abs_u``,
        ``max_abs_k`` (over K and the fallback rows), and ``fault_tolerance`` if asked.
    """
    K = np.asarray(K, dtype=float)
    dt = 1.0 / rate_hz
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnstableLoopWarning)
        pp = paper_plant(spec)
        out = {
            "gamma_certified": objective.gamma(spec, K),
            "gamma_certified_slycot": objective.gamma(spec, K, method="slycot"),
            "gamma_paper_plant": closed_loop_norm(pp, K),
            "gamma_paper_plant_slycot": closed_loop_norm(pp, K, method="slycot"),
        }
    out.update(spectral_radii(spec, K, dt))
    out.update(loop_response(spec, K, dt, rho=out["spectral_radius_zoh"]))
    out["max_abs_k"] = float(max([np.abs(K).max()] + [np.abs(v).max() for v in (fallback or {}).values()]))
    if scenarios:
        out["fault_tolerance"] = fault_tolerance(spec, K, fallback, rate_hz=rate_hz, e_range=e_range, pairs=pairs)
    return out


def loop_response(spec: ModelSpec, K, dt: float, *, rho: float | None = None, T: float | None = None) -> dict:
    """Tip settling (three states, ``sim.simulate.settling``) and max |u| of the ZOH loop from eq. (14).

    The loop is unstable when ``rho`` (its spectral radius, computed if not given) is >= 1 or the
    simulated deflection leaves ``sim.params.W_MAX``; then ``tip_settling_s`` and ``max_abs_u``
    are None (never nan).
    """
    if rho is None:
        rho = spectral_radius_zoh(spec, K, dt)
    with np.errstate(over="ignore", invalid="ignore"):
        tr = simulate(spec, K, dt=dt, T=DEFAULT_T if T is None else T)
        w_peak = finite_max_abs(tr.x[:, :spec.n])
    unstable = rho >= 1.0 or w_peak is None or w_peak > W_MAX
    out = settling(tr.t, tr.w_tip, unstable=unstable)
    out["max_abs_u"] = None if unstable else finite_max_abs(tr.u)
    return out
