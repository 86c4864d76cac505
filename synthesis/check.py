"""The ``check`` verb: re-certify a gain directory from its matrices.

:func:`check` reads a gain directory (:func:`synthesis.gains.read_gain_dir`), re-derives every
figure of its ``report.json`` from ``K.npz`` (:func:`synthesis.evaluation.evaluate`, the fault
scenarios) and refuses the first file and entry that disagrees, or a loop that is unstable at its
rate.
"""

from __future__ import annotations

import math
from pathlib import Path

from common.errors import GainFileError, ParameterError, UnstableLoopError
from sim.params import BeamParams, ModelSpec
from synthesis.evaluation import evaluate, fault_tolerance
from synthesis.gains import read_gain_dir
from synthesis.objective import Objective
from synthesis.scenarios import DEFAULT_E_RANGE, loop_radii, parse_e_range

__all__ = ["GAMMA_RTOL", "check", "gain_dir_model"]

#: Relative agreement required between a recorded and a recomputed gamma.
GAMMA_RTOL = 1e-6


def _check_rate(rate_hz, name="rate_hz"):
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not math.isfinite(rate_hz) or rate_hz <= 0:
        raise ParameterError(name, rate_hz, "must be a finite rate > 0 (Hz)")
    return float(rate_hz)


def _check_scenarios(path, rep, spec, gain_set, rate_hz, full):
    """The fault-scenario part of :func:`check`: (fault_tolerance dict, warning or None)."""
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
    if rate_hz is not None:
        _check_rate(rate_hz, "--rate")
    path = Path(path)
    gain_set = read_gain_dir(path, n=n, bc=bc, rate_hz=rate_hz)
    rep = gain_set.report
    report_path = path / "report.json"
    spec = _model_of(path, rep, gain_set)
    seg1 = gain_set.segments[0]
    objective = _objective_of(report_path, rep)
    m = evaluate(spec, gain_set.K, objective, rate_hz=seg1.control_rate_hz)
    _check_figures(path, rep, seg1, m)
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
        m["radii"] = loop_radii(m["fault_tolerance"]["scenarios"], rho_zoh=m["spectral_radius_zoh"],
                                rho_delay=m["spectral_radius_zoh_delay"],
                                rho_one_dead=m["spectral_radius_one_dead_no_fallback_rows"],
                                one_dead_segment=m["one_dead_no_fallback_rows_worst_segment"],
                                fallback_rows=m["fallback_rows"])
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


def gain_dir_model(path):
    """``(ModelSpec, GainSet)`` of a gain directory: the model its report.json describes, checked
    against the set's header (the check verb's reading, without the certificates)."""
    path = Path(path)
    gain_set = read_gain_dir(path)
    return _model_of(path, gain_set.report, gain_set), gain_set


def _model_of(path, rep, gain_set) -> ModelSpec:
    """The model report.json describes, checked against the set's header (N, hash, bc, method, rate)."""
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
    return spec


def _objective_of(report_path, rep) -> Objective:
    """report.json's objective, its control period checked."""
    try:
        objective = Objective.from_dict(rep["objective"])
    except (ParameterError, AttributeError, TypeError) as e:
        raise GainFileError(report_path, "objective", f"unreadable: {e}") from None
    dt = objective.dt
    if dt is not None and (isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt)
                           or dt <= 0):
        # Checked here so that the error names report.json, not only the evaluation that fails on it.
        raise GainFileError(report_path, "objective", f"dt={dt!r} is not a control period > 0 (s)")
    return objective


def _check_figures(path, rep, seg1, m) -> None:
    """The gammas of the YAMLs and every figure of report.json against ``m``, recomputed from K.npz."""
    report_path = path / "report.json"
    f1 = path / f"{seg1.label}.yaml"
    for key, rec in (("gamma_paper_plant", seg1.gamma_paper_plant), ("gamma_objective", seg1.gamma_objective)):
        want = m["gamma_paper_plant" if key == "gamma_paper_plant" else "gamma_certified"]
        if not _close(rec, want):
            raise GainFileError(f1, key, f"{rec!r} differs from the value recomputed from K.npz ({want!r})")
    keys = ["gamma_paper_plant", "gamma_certified", "spectral_radius_zoh", "spectral_radius_zoh_delay",
            "spectral_radius_one_dead_no_fallback_rows", "max_abs_k", "tip_settling_s", "max_abs_u"]
    if "spectral_radius_one_dead" in rep:       # the former name, kept one release; a set written before has it alone
        keys.append("spectral_radius_one_dead")
        if "spectral_radius_one_dead_no_fallback_rows" not in rep:
            keys.remove("spectral_radius_one_dead_no_fallback_rows")
    for key in keys:
        if key not in rep:
            raise GainFileError(report_path, key, "missing")
        rec = rep[key]
        mkey = "spectral_radius_one_dead_no_fallback_rows" if key == "spectral_radius_one_dead" else key
        if key in ("tip_settling_s", "max_abs_u") and (rec is None or m[key] is None):
            if rec is not None or m[key] is not None:
                raise GainFileError(report_path, key,
                                    f"{rec!r} differs from the value recomputed from K.npz ({m[key]!r})")
            continue
        if not isinstance(rec, (int, float)) or isinstance(rec, bool):
            raise GainFileError(report_path, key, f"{rec!r} is not a number")
        if not _close(float(rec), m[mkey], 1e-6 if key.startswith("gamma") else 1e-9):
            raise GainFileError(report_path, key, f"{rec!r} differs from the value recomputed from K.npz ({m[mkey]!r})")
    if rep.get("settling_status", m["settling_status"]) != m["settling_status"]:
        raise GainFileError(report_path, "settling_status", f"{rep['settling_status']!r} differs from the value "
                                                   f"recomputed from K.npz ({m['settling_status']!r})")
