"""Structured nonsmooth H-infinity synthesis (the class of hinfstruct / HIFOO).

The free entries theta of K (a mask: S of eq. (9), diagonal, or full) are
optimised by bounded quasi-Newton (L-BFGS-B, box ``|k_ij| <= k_max``) on
``f(theta) = ||T_zw(K(theta))||_inf``. Where the peak is attained at one
frequency with a simple top singular value, f is differentiable with

    d sigma_max = Re(u^H dT v),   dT = (D12 + Ccl R B2) dK R B1,   R = (s I - Acl)^-1,

so ``df/dK_ij = Re(conj(a_i) x_j)`` with ``x = R B1 v`` and ``a = D12^H u + B2^H R^H Ccl^H u``.
L-BFGS copes well with the kinks in practice (Lewis & Overton 2013); several
starts guard against poor local minima. Every returned gamma is recomputed from
the final K by :mod:`synthesis.hinf` with both methods.

A loop that is not stable gets a finite penalty ``PENALTY (1 + margin)`` with the
gradient of its spectral abscissa (or radius), so a line search backs off
instead of failing; a start that is not stable is first driven to stability by
minimising that margin.

The same objective serves discrete-time designs (``dt``): the ZOH plant, and the
loop where the neighbours' terms act one sample late (``delay=True``, state
``[x_k; x_k-1]``, ``u_k = K_self x_k + K_nb x_k-1``).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import Protocol

import numpy as np
import scipy.linalg
import scipy.optimize

from common.errors import ParameterError, UnstableLoopWarning
from synthesis.hinf import hinf_norm_with_peak
from synthesis.result import DesignResult, HistoryEntry
from synthesis.structure import check_gain, free_index, structure_mask

__all__ = ["GainMap", "HinfObjective", "SearchObjective", "minimise", "PENALTY", "diagonal_start", "delay_augment",
           "eigen_sensitivity", "eigen_excess"]

#: Value scale of the instability penalty (far above any norm met here).
PENALTY = 1e6


def delay_augment(A, *B):
    """The one-sample neighbour delay as a state augmentation (the only one in the code base).

    With the state ``[x_k; x_k-1]`` and ``u_k = K_self x_k + K_nb x_k-1`` the loop is
    ``A_aug + B_aug [K_self, K_nb]``.

    Parameters
    ----------
    A : ndarray, shape (nx, nx)
        Discrete open loop.
    *B : ndarray, shape (nx, m)
        Input matrices (control, disturbance, ...).

    Returns
    -------
    tuple
        ``(A_aug, B_aug, ...)``: ``A_aug = [[A, 0], [I, 0]]`` (2nx, 2nx), each ``B_aug = [B; 0]``.
    """
    nx = A.shape[0]
    Z = np.zeros((nx, nx))
    return (np.block([[A, Z], [np.eye(nx), Z]]),) + tuple(np.vstack([b, np.zeros_like(b)]) for b in B)


def eigen_sensitivity(lam, y, x, B, discrete: bool = True):
    """Gradient of one eigenvalue's margin with respect to K in ``Acl = A + B K``.

    ``d lambda = y^H B dK x / (y^H x)`` (left and right eigenvectors y, x of Acl), so the
    margin ``|lambda|`` (discrete) or ``Re lambda`` (continuous) has the gradient
    ``Re(conj(lambda) dlam) / |lambda|`` or ``Re(dlam)``.

    Parameters
    ----------
    lam : complex
    y, x : ndarray, shape (nx,)
        Left and right eigenvectors of lam.
    B : ndarray, shape (nx, m)
    discrete : bool

    Returns
    -------
    ndarray, shape (m, nx)
        d margin / d K.
    """
    d_lambda = np.outer(B.T @ y.conj(), x) / (y.conj() @ x)
    if not discrete:
        return d_lambda.real
    return (np.conj(lam) * d_lambda).real / max(abs(lam), 1e-300)


def eigen_excess(Acl, B, target: float, discrete: bool = True, eig=None):
    """``sum_i max(0, m_i - target)^2`` over every eigenvalue's margin m_i, and its gradient in K.

    m_i is ``|lambda_i|`` (discrete) or ``Re lambda_i`` (continuous). Unlike the largest margin
    alone it is differentiable where several eigenvalues sit on the boundary together.

    Parameters
    ----------
    Acl : ndarray, shape (nx, nx)
        Closed loop ``A + B K``.
    B : ndarray, shape (nx, m)
    target : float
    eig : tuple, optional
        ``(lam, VL, VR)`` of Acl if already computed.

    Returns
    -------
    (float, ndarray of shape (m, nx))
    """
    lam, VL, VR = scipy.linalg.eig(Acl, left=True, right=True) if eig is None else eig
    m = np.abs(lam) if discrete else lam.real
    excess = np.maximum(m - target, 0.0)
    G = np.zeros((B.shape[1], Acl.shape[0]))
    for k in np.nonzero(excess > 0)[0]:
        G += 2.0 * excess[k] * eigen_sensitivity(lam[k], VL[:, k], VR[:, k], B, discrete)
    return float(np.sum(excess ** 2)), G


class GainMap:
    """theta (free entries) -> gain, and gain gradients -> theta gradients.

    Parameters
    ----------
    n : int
        N segments.
    mask : ndarray of bool, shape (N, 2N), optional
        Pattern of the free entries; default S.
    delay : bool
        Split K into the own-segment entries (current sample) and the neighbours'
        entries (previous sample): ``Kaug = [K_self, K_nb]``, shape (N, 4N).
    """

    def __init__(self, n: int, mask=None, delay: bool = False):
        self.n = n
        self.mask = structure_mask(n) if mask is None else np.asarray(mask, dtype=bool)
        self.rows, self.cols = free_index(n, self.mask)
        self.delay = bool(delay)
        self.p = self.rows.size
        own = self.rows == (self.cols % n)
        self.aug_cols = np.where(own | (not self.delay), self.cols, self.cols + 2 * n)
        self.width = 4 * n if self.delay else 2 * n

    def K(self, theta) -> np.ndarray:
        """The gain K of shape (N, 2N) (own and neighbours' entries together)."""
        K = np.zeros((self.n, 2 * self.n))
        K[self.rows, self.cols] = theta
        return K

    def theta(self, K) -> np.ndarray:
        K = check_gain(K, self.n, mask=self.mask)
        return K[self.rows, self.cols].copy()

    def Kaug(self, theta) -> np.ndarray:
        K = np.zeros((self.n, self.width))
        K[self.rows, self.aug_cols] = theta
        return K

    def grad(self, Gaug) -> np.ndarray:
        return Gaug[self.rows, self.aug_cols]


class SearchObjective(Protocol):
    """What :func:`minimise` needs of an objective (:class:`HinfObjective`,
    :class:`synthesis.sampled.SettlingObjective`).

    Attributes
    ----------
    gmap : GainMap
    B2 : ndarray, shape (nx, m)
        Control input matrix of the (possibly delay-augmented) loop ``A + B2 Kaug``.
    dt : float or None
        Sample period, s; None for a continuous loop.
    method, tol
        Norm (or cost) and accuracy used during the search, recorded in the result.
    history_step : str
        Label of the history entries (``<history_step>-start<i>``).
    evaluations : int
        Objective evaluations so far.
    """

    gmap: GainMap
    B2: np.ndarray
    dt: float | None
    method: str
    tol: float
    history_step: str
    evaluations: int

    def closed_loop(self, theta) -> tuple: ...

    def margin(self, Acl) -> float: ...

    def set_scale(self, theta) -> None: ...

    def history_fields(self, value: float) -> dict:
        """Named content of the history entry of an iterate with search value ``value``
        (:data:`synthesis.result.HISTORY_QUANTITIES`)."""
        ...

    def value_grad(self, theta) -> tuple: ...

    def certify(self, theta, method=None, tol=None) -> float: ...


class HinfObjective:
    """``theta -> ||T_zw||_inf`` and its gradient, for a plant under ``u = K(theta) x``.

    Parameters
    ----------
    A, B1, B2, C1, D11, D12 : ndarray
        Open-loop plant, continuous (``dt=None``) or discrete.
    gmap : GainMap
    dt : float, optional
        Sample period of a discrete plant, s.
    method : {"bbbs", "slycot"}
        Norm used during the search. ``bbbs`` is warm-started at the peak frequencies of the
        previous evaluations (:func:`synthesis.hinf.hinf_norm_with_peak` ``hints``), which
        saves Hamiltonian tests and makes an evaluation cheaper than AB13DD's (measured in
        docs/SYNTHESIS.md).
    tol : float
        Relative accuracy of the norm during the search.
    n_hints : int
        How many recent peak frequencies are kept as hints (an optimum of a nonsmooth
        H-infinity problem usually has several active peaks).
    """

    def __init__(self, A, B1, B2, C1, D11, D12, gmap: GainMap, *, dt=None, method="bbbs", tol=1e-7,
                 n_hints: int = 2):
        self.gmap = gmap
        self.hints: list[float] = []
        self.n_hints = n_hints
        self.dt = dt
        self.method = method
        self.tol = tol
        if gmap.delay:
            if dt is None:
                raise ParameterError("delay", True, "a one-sample delay needs a discrete-time plant (dt)")
            A, B1, B2 = delay_augment(A, B1, B2)
            C1 = np.hstack([C1, np.zeros_like(C1)])
        self.A, self.B1, self.B2, self.C1, self.D11, self.D12 = A, B1, B2, C1, D11, D12
        self.evaluations = 0
        #: Label of the history entries: L-BFGS-B iterates of gamma.
        self.history_step = "lbfgs"

    def set_scale(self, theta):
        """Nothing to normalise: gamma is reported as it is (the interface of :class:`SearchObjective`)."""

    def history_fields(self, value: float) -> dict:
        """The history entry's content for an iterate whose search value is ``value``: its gamma by
        the search norm (inf where the iterate was penalised as unstable)."""
        return {"gamma_search": math.inf if value >= PENALTY else value}

    @classmethod
    def from_plant(cls, plant, gmap: GainMap, **kw):
        return cls(plant.A, plant.B1, plant.B2, plant.C1, plant.D11, plant.D12, gmap, **kw)

    def closed_loop(self, theta):
        Ka = self.gmap.Kaug(theta)
        return self.A + self.B2 @ Ka, self.B1, self.C1 + self.D12 @ Ka, self.D11

    def margin(self, Acl) -> float:
        """Spectral abscissa (continuous) or spectral radius - 1 (discrete): < 0 iff stable."""
        lam = np.linalg.eigvals(Acl)
        return float(lam.real.max() if self.dt is None else np.abs(lam).max() - 1.0)

    def margin_grad(self, theta):
        """(margin, d margin / d theta) from the critical eigenvalue's left/right eigenvectors."""
        Acl, _, _, _ = self.closed_loop(theta)
        lam, VL, VR = scipy.linalg.eig(Acl, left=True, right=True)
        key = lam.real if self.dt is None else np.abs(lam)
        k = int(np.argmax(key))
        G = eigen_sensitivity(lam[k], VL[:, k], VR[:, k], self.B2, self.dt is not None)
        m = float(lam[k].real if self.dt is None else abs(lam[k]) - 1.0)
        return m, self.gmap.grad(G)

    def value_grad(self, theta):
        """(gamma, gradient), shape (p,); a penalty with the margin's gradient if unstable."""
        self.evaluations += 1
        Acl, B1, Ccl, D = self.closed_loop(theta)
        if self.margin(Acl) >= (-1e-12 if self.dt is None else -1e-13):
            m, g = self.margin_grad(theta)
            return PENALTY * (1.0 + max(m, 0.0)), PENALTY * g
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnstableLoopWarning)
            peak = hinf_norm_with_peak(Acl, B1, Ccl, D, method=self.method, tol=self.tol, dt=self.dt,
                                       hints=self.hints)
        self._remember(peak.omega)
        if not math.isfinite(peak.gamma):
            m, g = self.margin_grad(theta)
            return PENALTY * (1.0 + max(m, 0.0)), PENALTY * g
        if np.isinf(peak.point):
            return peak.gamma, np.zeros(self.gmap.p)
        M = peak.point * np.eye(Acl.shape[0]) - Acl
        lu = scipy.linalg.lu_factor(M)
        x = scipy.linalg.lu_solve(lu, B1 @ peak.v)
        y = scipy.linalg.lu_solve(lu, Ccl.T @ peak.u.conj(), trans=1)   # y^T = u^H Ccl M^-1
        a = self.D12.T @ peak.u.conj() + self.B2.T @ y                 # conj(a) in the notes above
        G = np.real(np.outer(a, x))
        return peak.gamma, self.gmap.grad(G)

    def _remember(self, w):
        if not (math.isfinite(w) and w > 0.0):
            return
        others = [h for h in self.hints if abs(h - w) > 1e-3 * w]
        keep = self.n_hints - 1                       # the newest peak takes the last place
        self.hints = (others[len(others) - keep:] if keep > 0 else []) + [float(w)]

    def certify(self, theta, method="bbbs", tol=1e-9):
        """Dense norm of the final iterate (inf if unstable)."""
        Acl, B1, Ccl, D = self.closed_loop(theta)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnstableLoopWarning)
            return hinf_norm_with_peak(Acl, B1, Ccl, D, method=method, tol=tol, dt=self.dt, vectors=False).gamma


def diagonal_start(n: int, gmap: GainMap, kw: float, kv: float) -> np.ndarray:
    """theta of ``K = -[kw I, kv I]`` (decentralised position and velocity feedback)."""
    K = np.hstack([-kw * np.eye(n), -kv * np.eye(n)])
    return gmap.theta(K * gmap.mask)


def _excess_grad(obj, theta, target):
    """Smooth surrogate ``sum_i max(0, m_i - target)^2`` over every eigenvalue's margin m_i
    (Re lambda, or |lambda| for discrete loops), with its gradient. Unlike the largest margin
    alone it is differentiable where many eigenvalues sit on the boundary together, as the
    undamped beam's do."""
    Acl = obj.closed_loop(theta)[0]
    v, G = eigen_excess(Acl, obj.B2, target, obj.dt is not None)
    return v, obj.gmap.grad(G)


def _stabilise(obj, theta, bounds, max_iter=300):
    """Drive a start to stability by minimising :func:`_excess_grad`; returns (theta, margin)."""
    target = -1e-3 if obj.dt is None else 1.0 - 1e-4
    scale = 1e8

    def f(t):
        v, g = _excess_grad(obj, t, target)
        return scale * v, scale * g

    res = scipy.optimize.minimize(f, theta, jac=True, method="L-BFGS-B", bounds=bounds,
                                  options={"maxiter": max_iter})
    return res.x, obj.margin(obj.closed_loop(res.x)[0])


@dataclasses.dataclass
class _Search:
    """What the multi-start search of :func:`minimise` carries from one start and iteration to the next.

    Attributes
    ----------
    t0 : float
        ``time.perf_counter()`` at the start of the search, s.
    history : list of HistoryEntry
    iterations : int
        L-BFGS-B iterations over every finished start.
    best_theta : ndarray or None
        The lowest certified value's iterate so far, and ``best_value`` that value.
    selected_theta : ndarray or None
        The best iterate on ``select`` so far, and ``selected_score`` its score.
    out_of_time : bool
        The wall-time budget ran out (the remaining starts are skipped).
    """

    t0: float
    history: list = dataclasses.field(default_factory=list)
    iterations: int = 0
    best_theta: np.ndarray | None = None
    best_value: float = math.inf
    selected_theta: np.ndarray | None = None
    selected_score: tuple = (math.inf,)
    out_of_time: bool = False
    stops: list = dataclasses.field(default_factory=list)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


@dataclasses.dataclass
class _StartState:
    """One start's L-BFGS-B progress: iterations done and the last objective value."""

    index: int
    iteration: int = 0
    value: float = math.inf


def _check_minimise_inputs(k_max, n_random, maxiter, max_seconds):
    """The boundary of :func:`minimise`: every argument's value, named in the message."""
    if not (isinstance(k_max, (int, float)) and math.isfinite(k_max) and k_max > 0):
        raise ParameterError("k_max", k_max, "must be a finite number > 0")
    for name, value in (("n_random", n_random), ("maxiter", maxiter)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ParameterError(name, value, "must be an integer >= 0")
    if max_seconds is not None and not (isinstance(max_seconds, (int, float)) and max_seconds > 0):
        raise ParameterError("max_seconds", max_seconds, "must be a number > 0 (s) or None")


def _initial_points(gmap: GainMap, k_max, starts, n_random, seed):
    """The starts, clipped to the box: the given ones (default diagonal) and n_random perturbations."""
    if starts is None:
        k0 = min(1.0, k_max)
        starts = [diagonal_start(gmap.n, gmap, k0, k0)]
    points = []
    for i, s in enumerate(starts):
        s = np.asarray(s, dtype=float)
        if s.shape != (gmap.p,):
            raise ParameterError(f"starts[{i}]", s.shape, f"must have shape ({gmap.p},)")
        points.append(np.clip(s, -k_max, k_max))
    rng = np.random.default_rng(seed)
    for _ in range(n_random):
        points.append(np.clip(points[0] + 0.1 * k_max * rng.standard_normal(gmap.p), -k_max, k_max))
    return points


def _consider(search: _Search, gmap: GainMap, select, theta):
    """Keep theta if it scores better on ``select`` than every iterate before it."""
    score = select(gmap.K(theta))
    score = score if isinstance(score, tuple) else (score,)
    if score < search.selected_score:
        search.selected_theta, search.selected_score = theta.copy(), score


def _run_start(obj, search: _Search, start: _StartState, theta0, bounds, *, maxiter, gtol, progress, select,
               max_seconds):
    """One L-BFGS-B run from theta0; records history, the selection and the best certified iterate."""
    obj.set_scale(theta0)

    def fun(theta):
        value, grad = obj.value_grad(theta)
        start.value = value
        return value, grad

    def callback(theta):
        start.iteration += 1
        if select is not None:
            _consider(search, obj.gmap, select, theta)
        search.history.append(HistoryEntry(start.iteration, f"{obj.history_step}-start{start.index}",
                                           wall_time_s=search.elapsed(), start=start.index,
                                           **obj.history_fields(float(start.value))))
        if progress is not None:
            progress(start.index, start.iteration, float(start.value))
        if max_seconds is not None and search.elapsed() > max_seconds:
            raise StopIteration

    res = scipy.optimize.minimize(fun, theta0, jac=True, method="L-BFGS-B", bounds=bounds, callback=callback,
                                  options={"maxiter": maxiter, "gtol": gtol, "ftol": 1e-12})
    search.iterations += start.iteration
    if max_seconds is not None and search.elapsed() > max_seconds:
        search.out_of_time = True
    # L-BFGS-B's own test: status 0 is convergence (pgtol or the relative reduction of f); 1 the
    # iteration or evaluation limit; 99 our time budget (StopIteration in the callback).
    message = "wall-time budget reached" if res.status == 99 else str(res.message)
    search.stops.append({"start": start.index, "iterations": start.iteration, "converged": res.status == 0,
                         "message": message})
    if select is not None:
        _consider(search, obj.gmap, select, res.x)
    value = obj.certify(res.x, method=obj.method, tol=obj.tol)
    if value < search.best_value:
        search.best_theta, search.best_value = res.x.copy(), value


def _chosen(search: _Search, select):
    """The iterate returned, and by what: the criterion's best if it found an admissible one, else the
    lowest certified objective value."""
    if select is not None and search.selected_theta is not None and math.isfinite(search.selected_score[0]):
        return search.selected_theta, f"criterion (score {search.selected_score})"
    return search.best_theta, "lowest objective value"


def minimise(obj: SearchObjective, k_max: float, *, starts=None, n_random: int = 2, seed: int = 0,
             maxiter: int = 300, gtol: float = 1e-7, progress=None, method_name: str = "nonsmooth",
             extra_options: dict | None = None, select=None, max_seconds: float | None = None) -> DesignResult:
    """Bounded multi-start L-BFGS-B on ``obj``; returns the best certified iterate.

    Parameters
    ----------
    obj : SearchObjective
        :class:`HinfObjective`, :class:`synthesis.sampled.SettlingObjective`, or another
        object with that interface.
    k_max : float
        Box bound ``|k_ij| <= k_max`` on every free entry.
    starts : list of ndarray, shape (p,) each, optional
        Initial theta vectors (clipped to the box); default a diagonal
        ``-[k I, k I]`` with ``k = min(1, k_max)``.
    n_random : int
        Further starts: the first start perturbed by ``k_max / 10`` times a seeded normal.
    seed : int
    maxiter : int
        L-BFGS-B iterations per start.
    progress : callable, optional
        ``progress(start, iteration, gamma)``, called once per iteration.
    select : callable, optional
        ``select(K) -> score`` (a tuple or float, lower is better, ``inf`` first entry if
        inadmissible). When given, every iterate of every start is scored and the best
        scoring one is returned instead of the lowest gamma: the descent generates
        candidates, the criterion picks.
    max_seconds : float, optional
        Wall-time budget of the search, s; the iterate reached when it runs out is kept and
        the remaining starts are skipped (recorded in the options).

    Returns
    -------
    DesignResult
        ``gamma_certified`` recomputed from the final K (dense BBBS).
    """
    _check_minimise_inputs(k_max, n_random, maxiter, max_seconds)
    search = _Search(t0=time.perf_counter())
    gmap = obj.gmap
    bounds = [(-k_max, k_max)] * gmap.p
    points = _initial_points(gmap, k_max, starts, n_random, seed)
    for index, theta0 in enumerate(points):
        if search.out_of_time:
            break
        if obj.margin(obj.closed_loop(theta0)[0]) >= 0:
            theta0, margin = _stabilise(obj, theta0, bounds)
            if margin >= 0:
                continue
        _run_start(obj, search, _StartState(index), theta0, bounds, maxiter=maxiter, gtol=gtol, progress=progress,
                   select=select, max_seconds=max_seconds)
    wall = search.elapsed()
    if search.best_theta is None:
        return DesignResult(K=gmap.K(points[0]), method=method_name, gamma_certified=math.inf,
                            iterations=search.iterations, history=search.history, wall_time_s=wall,
                            converged=False, message="no start could be stabilised")
    converged, message = _stopped(search)
    theta, selected = _chosen(search, select)
    gamma = obj.certify(theta)
    opts = {"k_max": float(k_max), "n_starts": len(points), "seed": int(seed), "maxiter": int(maxiter),
            "gtol": gtol, "search_norm": obj.method, "search_tol": obj.tol, "certify_norm": "bbbs",
            "certify_tol": 1e-9, "dt": obj.dt, "delay": gmap.delay, "n_free": int(gmap.p),
            "evaluations": int(obj.evaluations), "selected_by": selected, "max_seconds": max_seconds,
            "stopped_by_time_limit": search.out_of_time, "starts_stopped": search.stops}
    opts.update(extra_options or {})
    return DesignResult(K=gmap.K(theta), method=method_name, gamma_certified=float(gamma),
                        iterations=search.iterations, history=search.history, wall_time_s=wall, options=opts,
                        converged=converged and math.isfinite(gamma), message=message)


def _stopped(search: _Search):
    """(converged, message): every run start passed L-BFGS-B's convergence test; why each stopped."""
    ok = bool(search.stops) and all(s["converged"] for s in search.stops) and not search.out_of_time
    parts = [f"start {s['start']}: {s['message']} after {s['iterations']} iterations" for s in search.stops]
    if search.out_of_time:
        parts.append("remaining starts skipped (wall-time budget)")
    return ok, "; ".join(parts)
