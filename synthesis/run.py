"""The synthesis run: design, evaluate, refuse an unstable or failing design, write the gain directory.

:func:`run` is what ``python -m synthesis`` calls. A design that is unstable at its rate (or, for
``fault_tolerant``, misses a required scenario) is refused unless forced, with a setting at which
a stable design exists where one is found (:func:`find_stable_alternative`).
"""

from __future__ import annotations

import math
import platform
import time
from importlib import metadata
from pathlib import Path

from common.errors import GainFileError, UnstableLoopError
from common.outputs import check_dir_target
from sim.params import ModelSpec
from sim.simulate import settling_text
from synthesis.defaults import DEFAULT_K_MAX, DEFAULT_MAX_SECONDS, DEFAULT_METHOD, DEFAULT_RATE_HZ
from synthesis.design import check_settings, design
from synthesis.evaluation import evaluate, fault_tolerance, loop_response
from synthesis.fault_tolerant import limit_hint
from synthesis.gains import GAIN_DIR_TOOL, write_gain_dir
from synthesis.lower_bound import lower_bound
from synthesis.plant import paper_plant
from synthesis.report import build_report, figure_files
from synthesis.sampled import spectral_radius_zoh
from synthesis.scenarios import DEFAULT_E_RANGE, TARGET_RHO
from synthesis.structure import check_gain

__all__ = ["PAIRS_IN_REPORT_MAX_N", "run", "find_stable_alternative", "package_versions"]

#: The report lists every non-adjacent pair of dead segments up to this N (beyond it: ``check --full``).
PAIRS_IN_REPORT_MAX_N = 40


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
            resp = loop_response(s2, res.K, 1.0 / r)
            what = "worst required scenario" if m == "fault_tolerant" else "spectral radius"
            return (f"{flags} (designed and checked: {what} {rho:.6f} at {r:g} Hz, tip settling "
                    f"{settling_text(resp)})"), f"found in {time.perf_counter() - t0:.0f} s"
    return None, f"no design meets the target with {', '.join(tried)}"


def package_versions() -> dict:
    """Versions of Python and of the numerical packages, for the report (None: not installed)."""
    # Package metadata, not imports: importing python-control is slow (BENCHMARKS.md, "Measurements
    # behind the code").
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
    t0 = time.perf_counter()
    check_settings(method, k_max, rate_hz, pattern)
    parent = Path(out).parent if str(Path(out).parent) else Path(".")
    if not parent.is_dir():
        raise GainFileError(out, "", f"parent directory {str(parent)!r} does not exist")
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
    if not force:
        _refuse_failing(spec, method, objective, metrics, k_max=k_max, rate_hz=rate_hz, weights=weights, seed=seed,
                        e_range=e_range)
    lb = lower_bound(objective.plant(spec), dt=objective.dt, gamma_hi=metrics["gamma_certified"])
    lb_paper = lower_bound(paper_plant(spec))
    report = build_report(spec, res, objective, metrics, lb=lb, lb_paper=lb_paper, k_max=k_max, rate_hz=rate_hz,
                          wall_time_s=time.perf_counter() - t0, versions=package_versions(), command=command,
                          pattern=pattern)
    files = figure_files(spec, res, K, objective, rate_hz) if figures else {}
    if log is not None:
        files["synthesis.log"] = log()
    write_gain_dir(out, K, model_hash=spec.hash, bc=spec.bc, rate_hz=rate_hz, method=method,
                   gamma_objective=metrics["gamma_certified"], gamma_paper_plant=metrics["gamma_paper_plant"],
                   report=report, files=files, fallback=res.fallback, k_max=k_max, overwrite=overwrite)
    return report


def _refuse_failing(spec, method, objective, metrics, *, k_max, rate_hz, weights, seed, e_range) -> None:
    """Raise :class:`UnstableLoopError` for a design :func:`run` does not write unforced: not stable for its
    own objective, unstable at its rate, or (``fault_tolerant``) missing a required scenario. The message
    names a setting at which a stable design exists, where one is found."""
    if not math.isfinite(metrics["gamma_certified"]) and metrics["spectral_radius_zoh"] < 1.0:
        raise UnstableLoopError(f"the {method} design is not stable for its own objective "
                                f"({objective.describe()}); nothing written (--force writes it anyway)")
    if metrics["spectral_radius_zoh"] >= 1.0:
        alt = method if method in ("settle", "sampled", "fault_tolerant") else DEFAULT_METHOD
        where = None
        if method == "fault_tolerant":     # the grid of docs/FAULT_TOLERANCE.md knows its limits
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
    if method == "fault_tolerant" and not ft["required_ok"]:
        w = ft["worst_required"]
        where = limit_hint(spec, rate_hz, k_max, DEFAULT_E_RANGE if e_range is None else e_range)
        if where is None:
            hint, note = find_stable_alternative(spec, k_max=k_max, rate_hz=rate_hz, method="fault_tolerant",
                                                 seed=seed, e_range=e_range, failed_method="fault_tolerant")
            where = f"one exists with {hint}" if hint else note
        raise UnstableLoopError(
            f"the fault_tolerant design misses the target in scenario '{w['name']}' (spectral radius "
            f"{w['rho']:.6f} > {ft['target_rho']:g} at {rate_hz:g} Hz, without reconfiguration "
            f"{ft['worst_required_no_reconfig']['rho']:.6f}); {where}; nothing written (--force writes it anyway)")
