"""The paper's initialisation (Sec. IV-A) and Algorithms 1-3 for the BMI (10), K in S.

Entry point: :func:`design` ``(plant, method, **options) -> DesignResult`` for
``method`` in ``{"alg1", "alg2", "alg3"}``; :func:`initialise` runs IV-A alone
(its :class:`InitResult` can be passed to :func:`design` as ``init=`` so that the
three algorithms share one initialisation, as in the paper).

Every half-step is recorded as a :class:`synthesis.result.HistoryEntry` with two
numbers: ``gamma_lmi``, the exact LMI bound of the current pair (P, K)
(:func:`synthesis.bmi.lmi_gamma`: what the paper plots in Figs. 3a-5a), and
``gamma_certified``, the closed-loop H-infinity norm of the current K
(:func:`synthesis.hinf.closed_loop_norm`). ``gamma_certified <= gamma_lmi``
always (the LMI is a certificate).

Options (keyword arguments; every resolved value is recorded in
``DesignResult.options``; an unknown name raises :class:`common.errors.ParameterError`):

==================  =========  ==============================================================
option              default    meaning
==================  =========  ==============================================================
solver              "auto"     cvxpy solver of the K-step SDP (and of the SDP P-step): auto,
                               CLARABEL, CVXOPT, SCS, SDPA, MOSEK. auto = Clarabel when its
                               memory estimate is < 1.5 GB, else CVXOPT
margin              1e-7       strict LMIs as ``M <= -margin I``
pstep               "riccati"  P-step: "riccati" (bounded-real lemma, exact) or "sdp" (literal)
riccati_delta       1e-2       P from the Riccati equation at (1 + delta) ||T_zw(K)||_inf
riccati_interior    0.9        ... with the margin eta = interior * eta_max (see
                               synthesis.pstep.pstep_bounded_real: eta = 0 stalls the K-step)
eps                 1e-3       stop when |gamma_k - gamma_k-1| < eps (gamma_k: P-step value)
max_iter            30         iteration cap (alg3: 200)
max_time_s          None       wall-time cap of the iterations, s
alpha               0.5        Algorithm 2 averaging weight, in (0, 1)
eps1                0.5        Algorithm 3 trust region on K: max_ij |dK_ij| <= eps1
                               (entrywise max norm, gain units)
eps2                0.05       Algorithm 3 trust region on P: max_ij |dP_ij| <= eps2 * max|P|
                               (relative, because P has no natural unit)
p0                  "energy"   LMI (11) solution: closed form ("energy") or "sdp"
p0_eps              0.25       cross-term weight of the closed form, in (0, 1/2)
p0_t_factor         2.0        energy weight t = p0_t_factor * p0_eps * rho, > 1
p0_scale            1.0        overall scale of P0, in (0, 1] (keeps (11))
init                None       an InitResult to start from (skips IV-A)
start_K             None       start from this K in S instead of IV-A (P0: its P-step)
init_max_delta      100        IV-A: when constraining a row is infeasible with the current P,
                               redo the P-step with delta x10 (up to this) and retry
safeguard           True       reject a K-step whose exact LMI bound is worse than the
                               current K's with the same P (solver inaccuracy)
memory_budget       None       bytes a solver may use (default 60 % of MemAvailable)
progress            None       callable(str), called after every half-step with one line
seed                0          recorded only: Algorithms 1-3 are deterministic
==================  =========  ==============================================================
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings

import numpy as np

from common.errors import InfeasibleError, ParameterError, SolverError, UnstableLoopWarning
from synthesis.bmi import DEFAULT_MARGIN, lmi_gamma
from synthesis.controllability import controllability_p0
from synthesis.hinf import closed_loop_norm
from synthesis.kstep import kstep, row_masks
from synthesis.pstep import pstep_bounded_real, pstep_sdp
from synthesis.sdp import SOLVERS
from synthesis.result import DesignResult, HistoryEntry
from synthesis.structure import check_gain, structure_mask

__all__ = ["design", "initialise", "start_from", "InitResult", "METHODS", "DEFAULTS"]

METHODS = ("alg1", "alg2", "alg3")

DEFAULTS = {
    "solver": "auto", "margin": DEFAULT_MARGIN, "pstep": "riccati", "riccati_delta": 1e-2, "riccati_interior": 0.9,
    "eps": 1e-3, "max_iter": None, "max_time_s": None, "alpha": 0.5, "eps1": 0.5, "eps2": 0.05,
    "p0": "energy", "p0_eps": 0.25, "p0_t_factor": 2.0, "p0_scale": 1.0, "init": None, "start_K": None,
    "safeguard": True, "init_max_delta": 100.0, "memory_budget": None, "progress": None, "seed": 0,
}
_MAX_ITER = {"alg1": 30, "alg2": 30, "alg3": 200}
_NOT_RECORDED = ("init", "progress", "start_K")


@dataclasses.dataclass
class InitResult:
    """Outcome of the initialisation IV-A.

    Attributes
    ----------
    K : ndarray, shape (N, 2N)
        K0, in S.
    P : ndarray, shape (2N, 2N)
        P0 of the algorithms: the P-step's P for K0.
    gamma : float
        The last P-step's value (``||T_zw(K0)||_inf`` with the Riccati P-step).
    history : list of HistoryEntry
    wall_time_s : float
    options : dict
    """

    K: np.ndarray
    P: np.ndarray
    gamma: float
    history: list
    wall_time_s: float
    options: dict

    def save(self, path):
        """Write to an .npz file (K, P, gamma, history, options as JSON)."""
        np.savez(path, K=self.K, P=self.P, gamma=self.gamma, wall_time_s=self.wall_time_s,
                 history=json.dumps([h.to_dict() for h in self.history]),
                 options=json.dumps(self.options, default=str))

    @classmethod
    def load(cls, path) -> "InitResult":
        d = np.load(path, allow_pickle=False)
        return cls(K=d["K"], P=d["P"], gamma=float(d["gamma"]),
                   history=[HistoryEntry(**h) for h in json.loads(str(d["history"]))],
                   wall_time_s=float(d["wall_time_s"]), options=json.loads(str(d["options"])))


def _resolve(method: str, options: dict) -> dict:
    if method not in METHODS:
        raise ParameterError("method", method, f"must be one of {', '.join(METHODS)}")
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise ParameterError("option", unknown[0], f"unknown option of {method}; known: {', '.join(DEFAULTS)}")
    o = dict(DEFAULTS)
    o.update(options)
    if o["max_iter"] is None:
        o["max_iter"] = _MAX_ITER[method]
    checks = [("eps", o["eps"] > 0, "must be > 0"),
              ("max_iter", isinstance(o["max_iter"], int) and o["max_iter"] >= 1, "must be an integer >= 1"),
              ("alpha", 0 < o["alpha"] < 1, "must be in (0, 1)"),
              ("eps1", o["eps1"] > 0, "must be > 0"), ("eps2", o["eps2"] > 0, "must be > 0"),
              ("riccati_delta", o["riccati_delta"] > 0, "must be > 0"),
              ("riccati_interior", 0 <= o["riccati_interior"] < 1, "must be in [0, 1)"),
              ("margin", o["margin"] > 0, "must be > 0"),
              ("init_max_delta", o["init_max_delta"] > 0, "must be > 0"),
              ("p0_scale", 0 < o["p0_scale"] <= 1, "must be in (0, 1]: (11) is kept only by scaling down"),
              ("pstep", o["pstep"] in ("riccati", "sdp"), "must be 'riccati' or 'sdp'"),
              ("solver", o["solver"] in SOLVERS, f"must be one of {', '.join(SOLVERS)}")]
    if o["max_time_s"] is not None:
        checks.append(("max_time_s", o["max_time_s"] > 0, "must be > 0"))
    for name, ok, why in checks:
        if not ok:
            raise ParameterError(name, o[name], why)
    return o


class _Recorder:
    """Builds the history: the exact LMI bound and the certified norm of every half-step."""

    def __init__(self, plant, t0, progress):
        self.plant, self.t0, self.progress, self.entries = plant, t0, progress, []
        self.kmax = []          # max |K_ij| of every half-step: the gain growth

    def norm(self, K):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnstableLoopWarning)
            return closed_loop_norm(self.plant, K)

    def add(self, it, step, P, K, gamma_cert=None, gamma_lmi=None):
        gl = lmi_gamma(self.plant, P, K) if gamma_lmi is None else gamma_lmi
        gc = self.norm(K) if gamma_cert is None else gamma_cert
        e = HistoryEntry(iteration=it, step=step, gamma_lmi=float(gl), gamma_certified=float(gc),
                         wall_time_s=time.perf_counter() - self.t0)
        self.entries.append(e)
        self.kmax.append(float(np.abs(K).max()))
        if self.progress is not None:
            self.progress(f"{e.step} (iteration {e.iteration}): LMI bound {e.gamma_lmi:.6g}, certified "
                          f"{e.gamma_certified:.6g}, max|k| {self.kmax[-1]:.4g}, {e.wall_time_s:.1f} s")
        return e


def _pstep(plant, K, o, P_ref=None, trust=None):
    """P-step; returns (P, gamma_value, certified norm or None)."""
    if o["pstep"] == "riccati" and trust is None:
        P, g, info = pstep_bounded_real(plant, K, delta=o["riccati_delta"],
                                                interior=o["riccati_interior"])
        return P, g, g
    if o["pstep"] == "riccati":
        # Algorithm 3, problem (13): move from P_ref towards the bounded-real P* as far as the
        # trust region allows. Exact when P* is inside it; otherwise the best point of that
        # segment (the LMI bound is convex in P and smallest at P*).
        Ps, g, _ = pstep_bounded_real(plant, K, delta=o["riccati_delta"],
                                                interior=o["riccati_interior"])
        dP = Ps - P_ref
        big = float(np.abs(dP).max())
        t = 1.0 if big <= trust else trust / big
        P = P_ref + t * dP
        return P, lmi_gamma(plant, P, K), g
    P, _, info = pstep_sdp(plant, K, solver=o["solver"], margin=o["margin"], P_ref=P_ref, trust=trust,
                               budget=o["memory_budget"])
    # the bound this P certifies, not the solver's objective (a first-order solver's can lie below it)
    return P, info["gamma_lmi"], None


def _kstep(plant, P, mask, o, K_ref=None, trust=None):
    return kstep(plant, P, mask, K_ref=K_ref, trust=trust, solver=o["solver"], margin=o["margin"],
                     budget=o["memory_budget"])


def initialise(plant, **options) -> InitResult:
    """The initialisation IV-A.

    1. P0 from the controllability LMI (11) (option ``p0``, scaled by ``p0_scale``).
    2. "K without the sparsity constraint": the K-step of (10) with P0 and K unstructured
       (solved exactly: a generalised eigenvalue problem and a completed square), then the
       P-step.
    3. For r = N, N-1, ..., 1: the K-step with rows r..N of K constrained to S (rows above
       unconstrained, eliminated exactly), then the P-step.

    Options: those of :func:`design` (the ``alg*``-only ones are ignored).
    """
    o = _resolve("alg1", options)
    t0 = time.perf_counter()
    rec = _Recorder(plant, t0, o["progress"])
    n = plant.B2.shape[1]
    P0, p0info = controllability_p0(plant, method=o["p0"], eps=o["p0_eps"], t_factor=o["p0_t_factor"],
                                        solver=o["solver"], budget=o["memory_budget"])
    P = o["p0_scale"] * P0
    K, _, _ = _kstep(plant, P, np.ones((n, 2 * n), dtype=bool), o)
    rec.add(0, "init-K-unstructured", P, K)
    P, g, gc = _pstep(plant, K, o)
    rec.add(0, "init-P", P, K, gamma_cert=gc)
    backoffs = []
    for r in range(n - 1, -1, -1):
        mask = row_masks(range(r, n), n)
        delta = o["riccati_delta"]
        while True:
            try:
                Kn, _, _ = _kstep(plant, P, mask, o)
                break
            except SolverError as e:
                # Constraining row r need not be feasible with the P of the previous K (IV-A gives
                # no guarantee). Back off: the P-step of the same K at a 10x larger gap delta has
                # the same value but more room in (10) for the K-step.
                delta *= 10.0
                if delta > o["init_max_delta"]:
                    raise InfeasibleError(f"initialisation: constraining row {r + 1} to S is infeasible even "
                                          f"with the P-step gap delta={delta / 10:g}: {e}") from None
                backoffs.append({"row": r + 1, "delta": delta})
                P, g, gc = _pstep(plant, K, dict(o, riccati_delta=delta))
                rec.add(0, f"init-P-backoff-delta-{delta:g}", P, K, gamma_cert=gc)
        K = Kn
        rec.add(0, f"init-K-row-{r + 1}", P, K)
        P, g, gc = _pstep(plant, K, o)
        rec.add(0, "init-P", P, K, gamma_cert=gc)
    K = check_gain(K, n)
    rec_opts = {k: v for k, v in o.items() if k not in _NOT_RECORDED}
    rec_opts.update({"p0_" + k: v for k, v in p0info.items() if k not in ("method",)})
    rec_opts["max_abs_k_history"] = rec.kmax
    rec_opts["init_backoffs"] = backoffs
    return InitResult(K=K, P=P, gamma=float(g), history=rec.entries, wall_time_s=time.perf_counter() - t0,
                      options=rec_opts)


def start_from(plant, K0, **options) -> InitResult:
    """An InitResult from a given K0 in S (instead of IV-A): P0 is the P-step's P for K0."""
    o = _resolve("alg1", options)
    t0 = time.perf_counter()
    n = plant.B2.shape[1]
    K = check_gain(K0, n, name="start_K").copy()
    rec = _Recorder(plant, t0, o["progress"])
    P, g, gc = _pstep(plant, K, o)
    rec.add(0, "start-P", P, K, gamma_cert=gc)
    opts = {k: v for k, v in o.items() if k not in _NOT_RECORDED}
    opts.update({"start": "start_K", "max_abs_k_history": rec.kmax})
    return InitResult(K=K, P=P, gamma=float(g), history=rec.entries, wall_time_s=time.perf_counter() - t0,
                      options=opts)


def design(plant, method: str, **options) -> DesignResult:
    """Run Algorithm 1, 2 or 3 of the paper (after the initialisation IV-A).

    Parameters
    ----------
    plant : synthesis.plant.RegulatorPlant
    method : {"alg1", "alg2", "alg3"}
    **options
        See the module docstring.

    Returns
    -------
    DesignResult
        ``K`` in S, ``gamma_certified`` recomputed from K, ``gamma_lmi`` the exact LMI bound
        of the final (P, K), the history of every half-step (initialisation included, as
        iteration 0), ``options`` every choice made.
    """
    o = _resolve(method, options)
    t0 = time.perf_counter()
    n = plant.B2.shape[1]
    init, init_reused = _starting_point(plant, o, options)
    K = check_gain(init.K, n).copy()
    P = np.array(init.P, dtype=float)
    t_it = time.perf_counter()
    rec = _Recorder(plant, t0, o["progress"])
    rec.entries = [dataclasses.replace(h) for h in init.history]
    rec.kmax = list(init.options.get("max_abs_k_history", [float(np.abs(K).max())] * len(rec.entries)))
    S = structure_mask(n)
    gamma_prev = init.gamma
    converged, message, it = False, "", 0
    rejected = 0
    for it in range(1, o["max_iter"] + 1):
        P, K, gamma_k, kept = _iteration(plant, method, P, K, S, o, rec, it)
        rejected += kept
        if abs(gamma_k - gamma_prev) < o["eps"]:
            converged, message = True, f"|gamma_k - gamma_k-1| = {abs(gamma_k - gamma_prev):.3g} < eps"
            break
        gamma_prev = gamma_k
        if o["max_time_s"] is not None and time.perf_counter() - t_it > o["max_time_s"]:
            message = f"stopped at the time cap {o['max_time_s']} s"
            break
    else:
        message = f"stopped at max_iter={o['max_iter']}"
    gamma_cert = rec.norm(K)
    gamma_lmi = lmi_gamma(plant, P, K)
    if not np.isfinite(gamma_cert):
        raise InfeasibleError(f"{method}: final closed loop is unstable")
    rec_opts = {k: v for k, v in o.items() if k not in _NOT_RECORDED}
    rec_opts.update({"init_reused": init_reused, "init_wall_time_s": init.wall_time_s,
                     "iteration_wall_time_s": time.perf_counter() - t_it,
                     "kstep_rejected": rejected, "trust_region_norm": "entrywise max |.|",
                     "max_abs_k_history": rec.kmax, "start": init.options.get("start", "IV-A"),
                     "init_backoffs": init.options.get("init_backoffs", []),
                     "init": {k: v for k, v in init.options.items() if k.startswith("p0")}})
    return DesignResult(K=K, method=method, gamma_certified=float(gamma_cert), gamma_lmi=float(gamma_lmi),
                        iterations=it, history=rec.entries,
                        wall_time_s=time.perf_counter() - t0 + (init.wall_time_s if init_reused else 0.0),
                        options=rec_opts, converged=converged, message=message)


def _starting_point(plant, o, options):
    """``(InitResult, reused)``: the one given, a start from ``start_K``, or the initialisation IV-A."""
    init = o["init"]
    init_reused = init is not None
    if init is None and o["start_K"] is not None:
        init = start_from(plant, o["start_K"], **{k: v for k, v in options.items() if k != "start_K"})
    elif init is None:
        init = initialise(plant, **{k: v for k, v in options.items() if k != "init"})
    elif not isinstance(init, InitResult):
        raise ParameterError("init", type(init).__name__, "must be an InitResult")
    return init, init_reused


def _iteration(plant, method, P, K, S, o, rec, it):
    """Iteration ``it`` of Algorithm 1, 2 or 3: the K-step, then the P-step, each recorded.

    P : (2N, 2N) and K : (N, 2N) in; returns ``(P, K, gamma_k, kept)``, ``kept`` 1 when the
    safeguard refused the K-step's gain (it would have raised the LMI bound), else 0.
    """
    n = K.shape[0]
    kept = 0
    # K-step
    g_cur = lmi_gamma(plant, P, K)
    if method == "alg3":
        Kn, _, _ = _kstep(plant, P, S, o, K_ref=K, trust=o["eps1"])
    else:
        Kn, _, _ = _kstep(plant, P, S, o)
    g_new = lmi_gamma(plant, P, Kn)
    if o["safeguard"] and g_new > g_cur:
        kept = 1
        Kn = K
    if method == "alg2":
        Kn = K + o["alpha"] * (Kn - K)
    K = check_gain(Kn, n)
    rec.add(it, "K", P, K)
    # P-step
    if method == "alg3":
        tr = o["eps2"] * float(np.abs(P).max())
        P, gamma_k, gc = _pstep(plant, K, o, P_ref=P, trust=tr)
    else:
        Pn, gamma_k, gc = _pstep(plant, K, o)
        P = P + o["alpha"] * (Pn - P) if method == "alg2" else Pn
    rec.add(it, "P", P, K, gamma_cert=gc)
    return P, K, gamma_k, kept
