"""Design dispatch: one method's gain (and fallback rows) from a model, with the method's objective.

:func:`design` runs one method of :data:`synthesis.defaults.METHODS`: the paper's Algorithms 1-3
(:mod:`synthesis.paper`), the structured nonsmooth H-infinity search (:mod:`synthesis.nonsmooth`),
its sampled-data and settling variants (:mod:`synthesis.sampled`), and the default
``fault_tolerant`` design: the ``settle`` design (documented in ``docs/SYNTHESIS.md``: fastest tip
settling (5 %, initial condition (14), ZOH loop at the node rate) among gains with
``|k_ij| <= k_max`` that are stable at the node rate) together with fallback rows such that every
required fault scenario (:mod:`synthesis.scenarios`) has spectral radius <= 0.999
(:mod:`synthesis.fault_tolerant`, ``docs/FAULT_TOLERANCE.md``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from common.errors import ParameterError
from sim.beam import state_space
from sim.params import ModelSpec
from sim.simulate import simulate, zoh
from synthesis import paper
from synthesis.defaults import DEFAULT_K_MAX, DEFAULT_METHOD, DEFAULT_RATE_HZ, METHODS, PATTERNS
from synthesis.fault_tolerant import design_fault_tolerant
from synthesis.nonsmooth import GainMap, HinfObjective, diagonal_start, minimise
from synthesis.objective import objective_for
from synthesis.plant import paper_plant
from synthesis.sampled import SettlingObjective, sampled_problem, spectral_radius_zoh
from synthesis.scenarios import DEFAULT_E_RANGE, parse_e_range
from synthesis.structure import diagonal_mask, structure_mask

__all__ = ["SELECT_CHOICES", "check_settings", "search_starts", "criterion", "design"]


def check_settings(method, k_max, rate_hz, pattern):
    if method not in METHODS:
        raise ParameterError("method", method, f"unknown method (choose from {', '.join(METHODS)})")
    if pattern not in PATTERNS:
        raise ParameterError("pattern", pattern, f"unknown pattern (choose from {', '.join(PATTERNS)})")
    for name, v in (("k_max", k_max), ("rate", rate_hz)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ParameterError(name, v, "must be a finite number > 0")


def search_starts(spec, gmap, k_max, method):
    """Starts of the search: decentralised -[k I, k I], and (tridiagonal) a spatially shaped gain
    whose neighbour terms reverse the sign of the feedback on the short-wavelength modes, which
    the sample-and-hold delays push beyond the phase where plain position/velocity feedback damps."""
    n = spec.n
    k0 = min(1.0, k_max)
    s = [diagonal_start(n, gmap, k0, k0)]
    if method in ("sampled", "settle", "fault_tolerant") and gmap.mask[0, 1]:
        T = np.eye(n, k=1) + np.eye(n, k=-1)
        a = min(0.3, k_max)
        b = min(3.0, k_max)
        K = np.hstack([-a * np.eye(n) - b * T, -a * np.eye(n) - a * T])
        s.append(K[gmap.mask])
    return s


def criterion(spec: ModelSpec, rate_hz: float = DEFAULT_RATE_HZ):
    """The default design criterion as a score function ``K -> (settling_s, max_abs_u)``.

    Lower is better; ``(inf, inf)`` unless the ZOH loop at ``rate_hz`` is stable (every term
    sampled at t_k, as the lockstep node graph runs it; the one-sample-late loop is reported
    beside it, not required). The settling
    time is :func:`sim.simulate.tip_settling_time` of the ZOH simulation from eq. (14).
    """
    dt = 1.0 / rate_hz
    A, B, _, _ = state_space(spec)
    ab = zoh(A, B, dt)

    def score(K):
        if spectral_radius_zoh(ab, K, dt) >= 1.0:
            return (math.inf, math.inf)
        with np.errstate(over="ignore", invalid="ignore"):
            tr = simulate(spec, K, dt=dt)
        return (tr.settling_time(), float(np.abs(tr.u).max()))
    return score


SELECT_CHOICES = ("criterion", "gamma")


def design(spec: ModelSpec, method: str = DEFAULT_METHOD, *, k_max: float = DEFAULT_K_MAX, weights=None,
           rate_hz: float = DEFAULT_RATE_HZ, delay: bool = False, pattern: str = "tridiagonal",
           solver: str | None = None, seed: int = 0, n_random: int = 1, maxiter: int = 300,
           select: str | None = None, max_seconds: float | None = None, progress=None, e_range=None):
    """Run one design method.

    Parameters
    ----------
    spec : ModelSpec
    method : {"settle", "fault_tolerant", "sampled", "nonsmooth", "alg1", "alg2", "alg3"}
    k_max : float
        Box bound on every gain entry (sampled, nonsmooth), in the units of K.
    weights : str or Weights, optional
        ``x=..,v=..,u=..[,D]`` or ``paper``.
    rate_hz : float
        Node control rate, Hz (the sampled design's period is 1 / rate).
    delay : bool
        Sampled design with the neighbours' terms one sample late.
    pattern : {"tridiagonal", "diagonal"}
    solver : str, optional
        LMI solver of Algorithms 1-3.
    select : {"criterion", "gamma"}, optional
        Which iterate of the descent is returned: the best on :func:`criterion` or the
        lowest objective value (default).
    progress : callable, optional
        ``progress(text)`` once per iteration.
    e_range : (float, float), optional
        Young's modulus factors LO, HI of the fault-tolerant design's scenarios
        (default :data:`synthesis.scenarios.DEFAULT_E_RANGE`).

    Returns
    -------
    (DesignResult, Objective)
        For ``fault_tolerant`` the result carries ``fallback`` (the three fallback matrices).
    """
    check_settings(method, k_max, rate_hz, pattern)
    if method == "fault_tolerant":
        return _design_fault_tolerant(spec, k_max=k_max, weights=weights, rate_hz=rate_hz, delay=delay,
                                      pattern=pattern, seed=seed, n_random=n_random, maxiter=maxiter,
                                      select=select, max_seconds=max_seconds, progress=progress, e_range=e_range)
    obj_def = objective_for(method, weights=weights, rate_hz=rate_hz, delay=delay)
    mask = structure_mask(spec.n) if pattern == "tridiagonal" else diagonal_mask(spec.n)
    if method in ("alg1", "alg2", "alg3"):
        if pattern != "tridiagonal":
            raise ParameterError("pattern", pattern, "the paper's algorithms design K in S (tridiagonal)")
        # an option left None takes the paper design's own default (synthesis.paper.DEFAULTS)
        opts = {k: v for k, v in (("solver", solver), ("seed", seed), ("progress", progress)) if v is not None}
        return paper.design(paper_plant(spec), method, **opts), obj_def
    plant = obj_def.plant(spec)
    if method == "settle":
        obj = SettlingObjective(spec, 1.0 / rate_hz, GainMap(spec.n, mask, delay=delay))
    elif obj_def.dt is None:
        obj = HinfObjective.from_plant(plant, GainMap(spec.n, mask))
    else:
        obj = sampled_problem(plant, obj_def.dt, mask=mask, delay=delay)
    label = "settling cost J/J(start)" if method == "settle" else "gamma"
    if progress is not None:
        def cb(si, it, g):
            progress(f"start {si} iteration {it}: {label} {g:.6g}")
    else:
        cb = None
    select = "gamma" if select is None else select
    if select not in SELECT_CHOICES:
        raise ParameterError("select", select, f"choose from {', '.join(SELECT_CHOICES)}")
    res = minimise(obj, k_max, starts=search_starts(spec, obj.gmap, k_max, method), n_random=n_random, seed=seed,
                   maxiter=maxiter, progress=cb, method_name=method,
                   select=criterion(spec, rate_hz) if select == "criterion" else None, max_seconds=max_seconds,
                   extra_options={"pattern": pattern, "objective": obj_def.describe(), "select": select,
                                  "weights": obj_def.to_dict()["weights"], "rate_hz": rate_hz,
                                  **({"settle_cost": getattr(obj, "weights"),
                                      "minimised": "time-weighted quadratic settling cost J of the ZOH loop "
                                                   "from eq. (14) (synthesis.sampled.SettlingObjective)",
                                      "objective": "reported H-inf figure: " + obj_def.describe(),
                                      "search_norm": None, "certify_norm": "bbbs (reported H-inf figure)"}
                                   if method == "settle" else {})})
    if method == "settle":
        res.options["settle_cost_J"] = res.gamma_certified
        res.gamma_certified = obj_def.gamma(spec, res.K)
    return res, obj_def


def _design_fault_tolerant(spec, *, k_max, weights, rate_hz, delay, pattern, seed, n_random, maxiter, select,
                           max_seconds, progress, e_range):
    """The ``fault_tolerant`` method: the settle design, then :mod:`synthesis.fault_tolerant`."""
    if delay:
        raise ParameterError("delay", True, "fault_tolerant checks the one-sample neighbour delay as a scenario; "
                                            "it takes no --delay")
    if pattern != "tridiagonal":
        raise ParameterError("pattern", pattern, "fault_tolerant designs K in S (tridiagonal)")
    e_range = parse_e_range(DEFAULT_E_RANGE if e_range is None else e_range)
    t0 = time.perf_counter()
    res, obj_def = design(spec, "settle", k_max=k_max, weights=weights, rate_hz=rate_hz, seed=seed,
                          n_random=n_random, maxiter=maxiter, select=select, max_seconds=max_seconds,
                          progress=progress)
    K, fb, info = design_fault_tolerant(spec, 1.0 / rate_hz, k_max=k_max, e_range=e_range, K0=res.K,
                                        maxiter=maxiter, progress=progress)
    res.options["settle_design_wall_time_s"] = res.wall_time_s
    res.options["fault_tolerant"] = {"e_range": list(e_range), **info}
    res.options["minimised"] = ("settle design (time-weighted settling cost J of the ZOH loop), then the "
                                "fallback rows (and, where needed, K) on the scenarios' eigenvalue excess "
                                "over the target spectral radius (synthesis.fault_tolerant)")
    res.K = K
    res.fallback = fb
    # converged stays the settle stage's (L-BFGS-B's own test in every start); the fault-tolerant
    # stage is judged by its scenarios (report "fault_tolerance", "required_ok").
    res.message = f"settle stage: {res.message}"
    res.method = "fault_tolerant"
    res.wall_time_s = time.perf_counter() - t0
    res.gamma_certified = obj_def.gamma(spec, K)
    return res, obj_def
