"""The synthesis pipeline as a Python API: design, evaluate, refuse, write; and re-check a gain directory.

``python -m synthesis`` is a thin shell over :func:`run` and :func:`check`.

The default design (``method="fault_tolerant"``) is the ``settle`` design (documented in
``docs/SYNTHESIS.md``: fastest tip settling (5 %, initial condition (14), ZOH loop at the node
rate) among gains with ``|k_ij| <= k_max`` that are stable at the node rate) together with
fallback rows such that every required fault scenario (``synthesis.scenarios``) has spectral
radius <= 0.999 (``docs/FAULT_TOLERANCE.md``).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import platform
import time
import warnings

import numpy as np

from common.errors import ParameterError, GainFileError, SoftArmError, UnstableLoopError, UnstableLoopWarning
from sim.params import ModelSpec, BeamParams
from synthesis.plant import Weights, paper_plant, weighted_plant
from synthesis.structure import check_gain, diagonal_mask, structure_mask

__all__ = ["METHODS", "PATTERNS", "DEFAULT_METHOD", "DEFAULT_K_MAX", "DEFAULT_WEIGHTS", "DEFAULT_RATE_HZ",
           "Objective", "objective_for", "design", "evaluate", "run", "check", "find_stable_alternative"]

METHODS = ("settle", "fault_tolerant", "sampled", "nonsmooth", "alg1", "alg2", "alg3")
PATTERNS = ("tridiagonal", "diagonal")
#: The default design: the settle design (fastest tip settling) with fallback rows, every required
#: fault scenario at spectral radius <= 0.999 (docs/FAULT_TOLERANCE.md).
DEFAULT_METHOD = "fault_tolerant"
DEFAULT_K_MAX = 10.0
#: Default weights of the sampled H-infinity design and of the H-infinity figure reported
#: for the settle design (disturbance amplification of the ZOH loop, no feedthrough).
DEFAULT_WEIGHTS = "x=1,v=0.3,u=0.1"
DEFAULT_RATE_HZ = 100.0
#: Wall-time budget of the search (s) of the CLI. None: the search ends by its iteration
#: limits only, so the same command gives the same gains whatever the machine's load
#: (design times: ``docs/BENCH_DEFAULT_DESIGN.md``).
DEFAULT_MAX_SECONDS = None
#: The report lists every non-adjacent pair of dead segments up to this N (beyond it: ``check --full``).
PAIRS_IN_REPORT_MAX_N = 40
#: Relative agreement required between a recorded and a recomputed gamma.
GAMMA_RTOL = 1e-6


@dataclasses.dataclass(frozen=True)
class Objective:
    """What a method minimises: the plant, the weights, continuous or ZOH (dt), delay.

    ``weights`` None means the paper's plant (8).
    """

    weights: Weights | None
    dt: float | None
    delay: bool = False

    def describe(self) -> str:
        plant = "paper plant (8)" if self.weights is None else f"weighted plant ({self.weights.spec_string()})"
        if self.dt is None:
            return f"continuous H-inf norm of the {plant}"
        return (f"discrete H-inf norm of the ZOH {plant} at dt={self.dt!r} s"
                + (", neighbours' terms one sample late" if self.delay else ""))

    def to_dict(self) -> dict:
        return {"weights": None if self.weights is None else self.weights.spec_string(), "dt": self.dt,
                "delay": self.delay, "description": self.describe()}

    @classmethod
    def from_dict(cls, d) -> "Objective":
        w = d.get("weights")
        return cls(None if w in (None, "paper") else Weights.parse(w), d.get("dt"), bool(d.get("delay", False)))

    def plant(self, spec: ModelSpec):
        return paper_plant(spec) if self.weights is None else weighted_plant(spec, self.weights)

    def gamma(self, spec: ModelSpec, K, *, method: str = "bbbs") -> float:
        """Certified objective norm of K (recomputed from K)."""
        from synthesis.nonsmooth import GainMap, HinfObjective
        from synthesis.sampled import sampled_problem
        plant = self.plant(spec)
        K = np.asarray(K, dtype=float)
        gmap = GainMap(spec.n, np.ones_like(K, dtype=bool), delay=self.delay)
        if self.dt is None:
            obj = HinfObjective.from_plant(plant, gmap, method=method)
        else:
            obj = sampled_problem(plant, self.dt, mask=np.ones_like(K, dtype=bool), delay=self.delay, method=method)
        return obj.certify(gmap.theta(K), method=method, tol=1e-9)


def _weights(text):
    if text is None or text == "paper":
        return None
    return text if isinstance(text, Weights) else Weights.parse(text)


def objective_for(method: str, *, weights=None, rate_hz: float = DEFAULT_RATE_HZ, delay: bool = False) -> Objective:
    """The H-infinity objective of a method: sampled -> ZOH weighted plant; settle -> the same
    figure (it minimises a settling cost, this is the norm reported beside it); nonsmooth ->
    continuous (paper plant unless weights are given); alg1-3 -> the paper's plant."""
    if method in ("sampled", "settle", "fault_tolerant"):
        return Objective(_weights(DEFAULT_WEIGHTS if weights is None else weights), 1.0 / rate_hz, delay)
    if delay:
        raise ParameterError("delay", True, "the neighbour delay applies to the sampled-loop methods "
                                            f"(settle, sampled) only, not {method!r}")
    if method == "nonsmooth":
        return Objective(_weights(weights), None)
    if weights not in (None, "paper"):
        raise ParameterError("weights", weights, f"method {method!r} designs for the paper's plant (8) only")
    return Objective(None, None)


def _check_rate(rate_hz, name="rate_hz"):
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not math.isfinite(rate_hz) or rate_hz <= 0:
        raise ParameterError(name, rate_hz, "must be a finite rate > 0 (Hz)")
    return float(rate_hz)


def _check_common(method, k_max, rate_hz, pattern):
    if method not in METHODS:
        raise ParameterError("method", method, f"unknown method (choose from {', '.join(METHODS)})")
    if pattern not in PATTERNS:
        raise ParameterError("pattern", pattern, f"unknown pattern (choose from {', '.join(PATTERNS)})")
    for name, v in (("k_max", k_max), ("rate", rate_hz)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ParameterError(name, v, "must be a finite number > 0")


def _starts(spec, gmap, k_max, method):
    """Starts of the search: decentralised -[k I, k I], and (tridiagonal) a spatially shaped gain
    whose neighbour terms reverse the sign of the feedback on the short-wavelength modes, which
    the sample-and-hold delays push beyond the phase where plain position/velocity feedback damps."""
    from synthesis.nonsmooth import diagonal_start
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
    from sim.simulate import simulate
    from synthesis.sampled import spectral_radius_zoh
    from sim.beam import state_space
    from sim.simulate import zoh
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
    _check_common(method, k_max, rate_hz, pattern)
    if method == "fault_tolerant":
        return _design_fault_tolerant(spec, k_max=k_max, weights=weights, rate_hz=rate_hz, delay=delay,
                                      pattern=pattern, seed=seed, n_random=n_random, maxiter=maxiter,
                                      select=select, max_seconds=max_seconds, progress=progress, e_range=e_range)
    obj_def = objective_for(method, weights=weights, rate_hz=rate_hz, delay=delay)
    mask = structure_mask(spec.n) if pattern == "tridiagonal" else diagonal_mask(spec.n)
    if method in ("alg1", "alg2", "alg3"):
        if pattern != "tridiagonal":
            raise ParameterError("pattern", pattern, "the paper's algorithms design K in S (tridiagonal)")
        try:
            from synthesis import paper
            paper_design = paper.design
        except (ImportError, AttributeError):
            raise SoftArmError(f"method {method!r}: synthesis.paper.design is not available in this "
                               "installation") from None
        opts = {"solver": solver, "seed": seed, "progress": progress}
        sig = inspect.signature(paper_design)
        takes_kw = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())
        opts = {k: v for k, v in opts.items() if v is not None and (takes_kw or k in sig.parameters)}
        res = paper_design(paper_plant(spec), method, **opts)
        return res, obj_def
    from synthesis.nonsmooth import GainMap, HinfObjective, minimise
    from synthesis.sampled import SettlingObjective, sampled_problem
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
    res = minimise(obj, k_max, starts=_starts(spec, obj.gmap, k_max, method), n_random=n_random, seed=seed,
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
    from synthesis.fault_tolerant import design_fault_tolerant
    from synthesis.scenarios import DEFAULT_E_RANGE, parse_e_range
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
    from synthesis.scenarios import (DEFAULT_E_RANGE, TARGET_RHO, ScenarioModels, pair_scenarios, parse_e_range,
                                     scenario_set, scenario_table, worst_settling)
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
    from synthesis.hinf import closed_loop_norm
    from synthesis.sampled import spectral_radii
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
    from sim.params import W_MAX
    from sim.simulate import DEFAULT_T, finite_max_abs, settling, simulate
    from synthesis.sampled import spectral_radius_zoh
    if rho is None:
        rho = spectral_radius_zoh(spec, K, dt)
    with np.errstate(over="ignore", invalid="ignore"):
        tr = simulate(spec, K, dt=dt, T=DEFAULT_T if T is None else T)
        w_peak = finite_max_abs(tr.x[:, :spec.n])
    unstable = rho >= 1.0 or w_peak is None or w_peak > W_MAX
    out = settling(tr.t, tr.w_tip, unstable=unstable)
    out["max_abs_u"] = None if unstable else finite_max_abs(tr.u)
    return out


def find_stable_alternative(spec: ModelSpec, *, k_max: float, rate_hz: float, weights=None, seed: int = 0,
                            max_seconds: float = 90.0, method: str = DEFAULT_METHOD, failed_method: str | None = None,
                            e_range=None):
    """Design and check settings until one gives a loop that is stable at its rate.

    Tried in order: the default method at the same rate (unless it is the one that failed),
    then ``method`` at 2, 4 and 8 times the rate, then Kelvin-Voigt damping 1e-4, 1e-3,
    1e-2 s at the rate. Each candidate is designed and checked (``fault_tolerant``: its worst
    required scenario against the target spectral radius; the others: the ZOH loop), with the
    settling of eq. (14); only such a setting is ever named.

    Returns
    -------
    (str or None, str)
        The hint (e.g. ``"--method settle --rate 100 (designed and checked: spectral radius
        0.997, tip settling 0.86 s)"``) or None, and a note on what was searched.
    """
    from synthesis.sampled import spectral_radius_zoh
    from synthesis.scenarios import TARGET_RHO

    def radius(m, s2, res, r):
        if m == "fault_tolerant":
            ft = fault_tolerance(s2, res.K, res.fallback, rate_hz=r, e_range=e_range, responses=False)
            return ft["worst_required"]["rho"], TARGET_RHO
        return spectral_radius_zoh(s2, res.K, 1.0 / r), 1.0

    t0 = time.perf_counter()
    cands = []
    if failed_method != DEFAULT_METHOD:
        cands.append((DEFAULT_METHOD, rate_hz, None, f"--method {DEFAULT_METHOD} --rate {rate_hz:g}"))
    for r in (2 * rate_hz, 4 * rate_hz, 8 * rate_hz):
        cands.append((method, r, None, f"--method {method} --rate {r:g}"))
    for tau in (1e-4, 1e-3, 1e-2):
        cands.append((method, rate_hz, tau, f"--method {method} --damping {tau:g} --damping-model kelvin_voigt"))
    tried = []
    for m, r, tau, flags in cands:
        left = max_seconds - (time.perf_counter() - t0)
        if left <= 0:
            return None, (f"stopped searching after {max_seconds:g} s (tried {', '.join(tried) or 'nothing'}; "
                          "none stable)")
        s2 = spec if tau is None else spec.replace(damping=tau, damping_model="kelvin_voigt")
        res, _ = design(s2, m, k_max=k_max, weights=weights if m == method else None, rate_hz=r, seed=seed,
                        n_random=0, maxiter=100, max_seconds=left, e_range=e_range)
        rho, lim = radius(m, s2, res, r)
        tried.append(flags)
        if rho < lim or (lim < 1.0 and rho <= lim):
            from sim.simulate import settling_text
            resp = loop_response(s2, res.K, 1.0 / r)
            what = "worst required scenario" if m == "fault_tolerant" else "spectral radius"
            return (f"{flags} (designed and checked: {what} {rho:.6f} at {r:g} Hz, tip settling "
                    f"{settling_text(resp)})"), f"found in {time.perf_counter() - t0:.0f} s"
    return None, f"no design meets the target with {', '.join(tried)}"


def _versions():
    # Package metadata, not imports: importing python-control is slow (BENCHMARKS.md, "Measurements
    # behind the code").
    from importlib import metadata
    v = {"python": platform.python_version()}
    for mod in ("numpy", "scipy", "slycot", "control", "cvxpy"):
        try:
            v[mod] = metadata.version(mod)
        except metadata.PackageNotFoundError:
            v[mod] = None
    return v


def run(spec: ModelSpec, out, *, method: str = DEFAULT_METHOD, k_max: float = DEFAULT_K_MAX, weights=None,
        rate_hz: float = DEFAULT_RATE_HZ, delay: bool = False, pattern: str = "tridiagonal",
        solver: str | None = None, seed: int = 0, n_random: int = 1, maxiter: int = 300, force: bool = False,
        select: str | None = None, max_seconds: float | None = DEFAULT_MAX_SECONDS, figures: bool = True,
        progress=None, command: str | None = None, e_range=None, overwrite: bool = False, log=None) -> dict:
    """Design, evaluate, refuse if unstable at the rate (unless ``force``), and write the gain directory.

    ``log``, a callable returning bytes, is written as ``synthesis.log`` (the full progress log).
    ``e_range`` (LO, HI factors of E) sets the scenarios of the report (and of the
    ``fault_tolerant`` design); the report holds the scenario table of every design. A
    ``fault_tolerant`` design with a required scenario above the target spectral radius is
    refused like an unstable one.

    Returns
    -------
    dict
        The report written as ``report.json``.

    Raises
    ------
    UnstableLoopError
        The design is unstable at ``rate_hz`` and ``force`` is False; the message names a
        rate or damping at which a stable design exists, where one was found.
    OutputExistsError
        ``out`` holds something this tool did not write (checked before any work; ``overwrite``
        replaces it).
    """
    from synthesis.gains import write_gain_dir
    from synthesis.report import build_report, figure_files
    from synthesis.lower_bound import lower_bound
    t0 = time.perf_counter()
    _check_common(method, k_max, rate_hz, pattern)
    from pathlib import Path
    parent = Path(out).parent if str(Path(out).parent) else Path(".")
    if not parent.is_dir():
        raise GainFileError(out, "", f"parent directory {str(parent)!r} does not exist")
    from common.outputs import check_dir_target
    from synthesis.gains import GAIN_DIR_TOOL
    check_dir_target(out, GAIN_DIR_TOOL, overwrite=overwrite)
    res, objective = design(spec, method, k_max=k_max, weights=weights, rate_hz=rate_hz, delay=delay,
                            pattern=pattern, solver=solver, seed=seed, n_random=n_random, maxiter=maxiter,
                            select=select, max_seconds=max_seconds, progress=progress, e_range=e_range)
    K = check_gain(res.K, spec.n)
    metrics = evaluate(spec, K, objective, rate_hz=rate_hz, fallback=res.fallback, e_range=e_range,
                       scenarios=True, pairs=spec.n <= PAIRS_IN_REPORT_MAX_N)
    if progress is not None:
        progress(f"certified: objective gamma {metrics['gamma_certified']:.6g}, paper plant "
                 f"{metrics['gamma_paper_plant']:.6g}, rho_zoh {metrics['spectral_radius_zoh']:.6f}")
    if not math.isfinite(metrics["gamma_certified"]) and metrics["spectral_radius_zoh"] < 1.0 and not force:
        raise UnstableLoopError(f"the {method} design is not stable for its own objective "
                                f"({objective.describe()}); nothing written (--force writes it anyway)")
    if metrics["spectral_radius_zoh"] >= 1.0 and not force:
        alt = method if method in ("settle", "sampled", "fault_tolerant") else DEFAULT_METHOD
        where = None
        if method == "fault_tolerant":     # the grid of docs/FAULT_TOLERANCE.md knows its limits
            from synthesis.fault_tolerant import limit_hint
            from synthesis.scenarios import DEFAULT_E_RANGE
            where = limit_hint(spec, rate_hz, k_max, DEFAULT_E_RANGE if e_range is None else e_range)
            where = None if where is None else "a fault-tolerant design " + where[len("one "):]
        if where is None:
            hint, note = find_stable_alternative(spec, k_max=k_max, rate_hz=rate_hz, method=alt,
                                                 weights=weights if method == alt else None, seed=seed,
                                                 failed_method=method, e_range=e_range)
            where = f"a stable design exists with {hint}" if hint else note
        raise UnstableLoopError(
            f"the {method} design is unstable at {rate_hz:g} Hz (spectral radius "
            f"{metrics['spectral_radius_zoh']:.6f}); {where}; nothing written (--force writes it anyway)")
    ft = metrics["fault_tolerance"]
    if method == "fault_tolerant" and not ft["required_ok"] and not force:
        w = ft["worst_required"]
        from synthesis.fault_tolerant import limit_hint
        from synthesis.scenarios import DEFAULT_E_RANGE
        where = limit_hint(spec, rate_hz, k_max, DEFAULT_E_RANGE if e_range is None else e_range)
        if where is None:
            hint, note = find_stable_alternative(spec, k_max=k_max, rate_hz=rate_hz, method="fault_tolerant",
                                                 seed=seed, e_range=e_range, failed_method="fault_tolerant")
            where = f"one exists with {hint}" if hint else note
        raise UnstableLoopError(
            f"the fault_tolerant design misses the target in scenario '{w['name']}' (spectral radius "
            f"{w['rho']:.6f} > {ft['target_rho']:g} at {rate_hz:g} Hz, without reconfiguration "
            f"{ft['worst_required_no_reconfig']['rho']:.6f}); {where}; nothing written (--force writes it anyway)")
    lb = lower_bound(objective.plant(spec), dt=objective.dt, gamma_hi=metrics["gamma_certified"])
    lb_paper = lower_bound(paper_plant(spec))
    report = build_report(spec, res, objective, metrics, lb=lb, lb_paper=lb_paper, k_max=k_max, rate_hz=rate_hz,
                          wall_time_s=time.perf_counter() - t0, versions=_versions(), command=command,
                          pattern=pattern)
    files = figure_files(spec, res, K, objective, rate_hz) if figures else {}
    if log is not None:
        files["synthesis.log"] = log()
    write_gain_dir(out, K, model_hash=spec.hash, bc=spec.bc, rate_hz=rate_hz, method=method,
                   gamma_objective=metrics["gamma_certified"], gamma_paper_plant=metrics["gamma_paper_plant"],
                   report=report, files=files, fallback=res.fallback, k_max=k_max, overwrite=overwrite)
    return report


def _check_scenarios(path, rep, spec, gain_set, rate_hz, full):
    """The fault-scenario part of :func:`check`: (fault_tolerance dict, warning or None)."""
    from synthesis.scenarios import DEFAULT_E_RANGE, parse_e_range
    report_path = path / "report.json"
    try:
        e_range = parse_e_range(rep.get("e_range", DEFAULT_E_RANGE))
    except ParameterError as e:
        raise GainFileError(report_path, "e_range", e.reason) from None
    ft = fault_tolerance(spec, gain_set.K, gain_set.fallback, rate_hz=rate_hz, e_range=e_range, responses=full,
                         pairs=full,
                         no_reconfig=full or gain_set.fallback is None)
    recorded = {r.get("name"): r for r in rep.get("scenarios") or [] if isinstance(r, dict)}
    recorded.update({r.get("name"): r for r in rep.get("pairs") or [] if isinstance(r, dict)})
    if recorded:
        keys = ["rho"] + (["rho_no_reconfig", "tip_settling_s", "tip_settling_no_reconfig_s", "max_abs_u",
                           "max_abs_u_no_reconfig"] if full else [])
        statuses = ["settling_status", "settling_status_no_reconfig"] if full else []
        for row in ft["scenarios"] + ft.get("pairs", []):
            rec = recorded.get(row["name"])
            if rec is None:
                if row.get("required", False):
                    raise GainFileError(report_path, "scenarios", f"scenario '{row['name']}' missing")
                continue
            for key in keys:
                if key not in row or key not in rec:
                    continue
                if row[key] is None and "settling_status" not in rec:
                    # a report from before the three-state settling gave the horizon (and an effort) for a
                    # loop that did not settle; its settled figures are still compared
                    continue
                if not _same_figure(rec[key], row[key]):
                    raise GainFileError(report_path, f"scenarios '{row['name']}' {key}",
                                        f"{rec[key]!r} differs from the value recomputed from K.npz ({row[key]!r})")
            for key in statuses:
                # a report written before the three-state scenario settling has no status: nothing to compare
                if key in row and key in rec and rec[key] != row[key]:
                    raise GainFileError(report_path, f"scenarios '{row['name']}' {key}",
                                        f"{rec[key]!r} differs from the value recomputed from K.npz ({row[key]!r})")
    w = ft["worst_required"]
    if not ft["required_ok"]:
        if gain_set.fallback is not None:
            raise GainFileError(path / "K.npz", f"scenario '{w['name']}'",
                                f"spectral radius {w['rho']:.6f} > {ft['target_rho']:g} with the fallback rows "
                                f"in force at {rate_hz:g} Hz")
        return ft, (f"warning: {path}: no fallback rows (format 1); worst scenario '{w['name']}' spectral radius "
                    f"{w['rho']:.6f} (target {ft['target_rho']:g})")
    if gain_set.fallback is None:
        return ft, (f"warning: {path}: no fallback rows (format 1); worst scenario '{w['name']}' spectral radius "
                    f"{w['rho']:.6f} (within the target {ft['target_rho']:g} without reconfiguration)")
    return ft, None


def _same_figure(recorded, recomputed) -> bool:
    """A recorded scenario figure against the recomputed one: both null (not settled, unstable), or
    numbers within 1e-9 relative."""
    if recorded is None or recomputed is None:
        return recorded is None and recomputed is None
    if not isinstance(recorded, (int, float)) or isinstance(recorded, bool):
        return False
    return _close(float(recorded), recomputed, 1e-9)


def _close(a, b, rtol=GAMMA_RTOL):
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)     # a forced, diverging loop has no finite max |u|
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= rtol * max(abs(a), abs(b), 1e-300)


def check(path, *, n: int | None = None, bc: str | None = None, rate_hz: float | None = None,
          full: bool = False, allow_unstable: bool = False) -> dict:
    """Re-certify a gain directory: YAMLs vs K.npz, model hash, gammas and spectral radii vs report.json,
    and the required fault scenarios (:mod:`synthesis.scenarios`) re-derived from ``K.npz``.

    A set whose ZOH loop is unstable at its rate is refused, forced or not, unless
    ``allow_unstable``. A set with fallback rows (format 2) whose required scenario exceeds the
    target spectral radius is refused (with ``allow_unstable``: a warning); a set without
    (format 1) passes with ``warning`` naming its worst scenario. ``full`` adds the loops
    without reconfiguration, the post-failure responses and the pairs of dead segments, each
    compared with report.json where it records them.

    Returns
    -------
    dict
        The recomputed figures; ``fault_tolerance`` (:func:`fault_tolerance`), ``warning`` (str or
        None).

    Raises
    ------
    GainFileError
        Naming the first file and entry that is wrong.
    UnstableLoopError
        The ZOH loop is unstable at the set's rate (spectral radius >= 1), forced or not,
        unless ``allow_unstable``.
    """
    from pathlib import Path
    from synthesis.gains import read_gain_dir
    if rate_hz is not None:
        _check_rate(rate_hz, "--rate")
    path = Path(path)
    gain_set = read_gain_dir(path, n=n, bc=bc, rate_hz=rate_hz)
    rep = gain_set.report
    report_path = path / "report.json"
    if not isinstance(rep, dict):
        raise GainFileError(report_path, "", "is not a JSON object")
    for key in ("n", "bc", "params", "damping", "damping_model", "rate_hz", "objective", "method"):
        if key not in rep:
            raise GainFileError(report_path, key, "missing")
    if rep["n"] != gain_set.n:
        raise GainFileError(report_path, "n", f"{rep['n']!r} differs from K.npz (N={gain_set.n})")
    try:
        spec = ModelSpec(params=BeamParams.from_dict(rep["params"]), n=gain_set.n, bc=rep["bc"],
                         damping=rep["damping"], damping_model=rep["damping_model"])
    except ParameterError as e:
        # The field can be any key of report.json's params, a newline included: quoted unless printable.
        field = e.field if isinstance(e.field, str) and e.field.isprintable() else repr(e.field)
        raise GainFileError(report_path, field, e.reason) from None
    seg1 = gain_set.segments[0]
    f1 = path / f"{seg1.label}.yaml"
    if seg1.model_hash != spec.hash:
        raise GainFileError(f1, "model_hash",
                            f"{seg1.model_hash} is not the hash of the model in report.json ({spec.hash})")
    if rep.get("model_hash") != spec.hash:
        raise GainFileError(report_path, "model_hash",
                            f"{rep.get('model_hash')!r} differs from the model's {spec.hash}")
    if seg1.bc != spec.bc:
        raise GainFileError(f1, "bc", f"{seg1.bc!r} differs from report.json's {spec.bc!r}")
    if seg1.method != rep["method"]:
        raise GainFileError(f1, "method", f"{seg1.method!r} differs from report.json's {rep['method']!r}")
    rate = rep["rate_hz"]
    # A number first: float() of a string or a list would raise instead of naming the entry.
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or float(rate) != seg1.control_rate_hz:
        raise GainFileError(report_path, "rate_hz", f"{rate!r} differs from the YAMLs' {seg1.control_rate_hz!r}")
    try:
        objective = Objective.from_dict(rep["objective"])
    except (ParameterError, AttributeError, TypeError) as e:
        raise GainFileError(report_path, "objective", f"unreadable: {e}") from None
    dt = objective.dt
    if dt is not None and (isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt)
                           or dt <= 0):
        # Checked here so that the error names report.json, not only the evaluation that fails on it.
        raise GainFileError(report_path, "objective", f"dt={dt!r} is not a control period > 0 (s)")
    m = evaluate(spec, gain_set.K, objective, rate_hz=seg1.control_rate_hz)
    for key, rec in (("gamma_paper_plant", seg1.gamma_paper_plant), ("gamma_objective", seg1.gamma_objective)):
        want = m["gamma_paper_plant" if key == "gamma_paper_plant" else "gamma_certified"]
        if not _close(rec, want):
            raise GainFileError(f1, key, f"{rec!r} differs from the value recomputed from K.npz ({want!r})")
    for key in ("gamma_paper_plant", "gamma_certified", "spectral_radius_zoh", "spectral_radius_zoh_delay",
                "spectral_radius_one_dead", "max_abs_k", "tip_settling_s", "max_abs_u"):
        if key not in rep:
            raise GainFileError(report_path, key, "missing")
        rec = rep[key]
        if key in ("tip_settling_s", "max_abs_u") and (rec is None or m[key] is None):
            if rec is not None or m[key] is not None:
                raise GainFileError(report_path, key,
                                    f"{rec!r} differs from the value recomputed from K.npz ({m[key]!r})")
            continue
        if not isinstance(rec, (int, float)) or isinstance(rec, bool):
            raise GainFileError(report_path, key, f"{rec!r} is not a number")
        if not _close(float(rec), m[key], 1e-6 if key.startswith("gamma") else 1e-9):
            raise GainFileError(report_path, key, f"{rec!r} differs from the value recomputed from K.npz ({m[key]!r})")
    if rep.get("settling_status", m["settling_status"]) != m["settling_status"]:
        raise GainFileError(report_path, "settling_status", f"{rep['settling_status']!r} differs from the value "
                                                   f"recomputed from K.npz ({m['settling_status']!r})")
    if m["spectral_radius_zoh"] >= 1.0 and not allow_unstable:
        raise UnstableLoopError(f"{path}: the closed loop is unstable at {seg1.control_rate_hz:g} Hz (spectral "
                                f"radius {m['spectral_radius_zoh']:.6f}"
                                f"{', written with --force' if rep.get('forced') else ''}); "
                                "refused (--allow-unstable accepts it)")
    try:
        m["fault_tolerance"], m["warning"] = _check_scenarios(path, rep, spec, gain_set, seg1.control_rate_hz, full)
    except GainFileError as e:
        if not (allow_unstable and str(e.entry).startswith("scenario")):
            raise
        m["fault_tolerance"], m["warning"] = None, f"warning: {e} (accepted: --allow-unstable)"
    m["n"] = gain_set.n
    m["rate_hz"] = seg1.control_rate_hz
    m["method"] = rep["method"]
    m["fallback_rows"] = gain_set.fallback is not None
    if m["fault_tolerance"] is not None:
        from synthesis.scenarios import loop_radii
        m["radii"] = loop_radii(m["fault_tolerance"]["scenarios"], rho_zoh=m["spectral_radius_zoh"],
                                rho_delay=m["spectral_radius_zoh_delay"], rho_one_dead=m["spectral_radius_one_dead"],
                                one_dead_segment=m["one_dead_worst_segment"], fallback_rows=m["fallback_rows"])
        _check_radii(report_path, rep, m["radii"])
    return m


def _check_radii(report_path, rep, radii) -> None:
    """report.json's ``radii`` (where it has them) against the recomputed ones."""
    recorded = rep.get("radii")
    if not isinstance(recorded, dict):
        return
    for k, v in radii.items():
        r = recorded.get(k)
        if (v is None) != (r is None):
            raise GainFileError(report_path, f"radii {k}", f"{r!r} differs from the value recomputed from K.npz "
                                                           f"({v!r})")
        if v is None:
            continue
        if (not isinstance(r, dict) or r.get("scenario") != v["scenario"]
                or not _same_figure(r.get("rho"), v["rho"])):
            raise GainFileError(report_path, f"radii {k}", f"{r!r} differs from the value recomputed from K.npz "
                                                           f"(rho {v['rho']!r}, '{v['scenario']}')")
