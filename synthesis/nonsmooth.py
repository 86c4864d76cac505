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

import math
import time
import warnings

import numpy as np
import scipy.linalg
import scipy.optimize

from common.errors import ParameterError, UnstableLoopWarning
from synthesis.hinf import hinf_norm_with_peak
from synthesis.result import DesignResult, HistoryEntry
from synthesis.structure import check_gain, free_index, structure_mask

__all__ = ["GainMap", "HinfObjective", "minimise", "PENALTY", "diagonal_start", "delay_augment",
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
    dl = np.outer(B.T @ y.conj(), x) / (y.conj() @ x)
    if not discrete:
        return dl.real
    return (np.conj(lam) * dl).real / max(abs(lam), 1e-300)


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
    ex = np.maximum(m - target, 0.0)
    G = np.zeros((B.shape[1], Acl.shape[0]))
    for k in np.nonzero(ex > 0)[0]:
        G += 2.0 * ex[k] * eigen_sensitivity(lam[k], VL[:, k], VR[:, k], B, discrete)
    return float(np.sum(ex ** 2)), G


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
        previous evaluations (:func:`synthesis.hinf.hinf_norm_with_peak` ``hints``): at N = 40,
        29 ms per evaluation against 36 ms with AB13DD, and 1.5 instead of 2.1 Hamiltonian
        tests per evaluation (docs/SYNTHESIS.md).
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
            pk = hinf_norm_with_peak(Acl, B1, Ccl, D, method=self.method, tol=self.tol, dt=self.dt,
                                     hints=self.hints)
        self._remember(pk.omega)
        if not math.isfinite(pk.gamma):
            m, g = self.margin_grad(theta)
            return PENALTY * (1.0 + max(m, 0.0)), PENALTY * g
        if np.isinf(pk.point):
            return pk.gamma, np.zeros(self.gmap.p)
        M = pk.point * np.eye(Acl.shape[0]) - Acl
        lu = scipy.linalg.lu_factor(M)
        x = scipy.linalg.lu_solve(lu, B1 @ pk.v)
        y = scipy.linalg.lu_solve(lu, Ccl.T @ pk.u.conj(), trans=1)   # y^T = u^H Ccl M^-1
        a = self.D12.T @ pk.u.conj() + self.B2.T @ y                 # conj(a) in the notes above
        G = np.real(np.outer(a, x))
        return pk.gamma, self.gmap.grad(G)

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


def minimise(obj: HinfObjective, k_max: float, *, starts=None, n_random: int = 2, seed: int = 0,
             maxiter: int = 300, gtol: float = 1e-7, progress=None, method_name: str = "nonsmooth",
             extra_options: dict | None = None, select=None, max_seconds: float | None = None) -> DesignResult:
    """Bounded multi-start L-BFGS-B on ``obj``; returns the best certified iterate.

    Parameters
    ----------
    obj : HinfObjective
    k_max : float
        Box bound ``|k_ij| <= k_max`` on every free entry.
    starts : list of ndarray, optional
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
        Wall-time budget of the search; the iterate reached when it runs out is kept and
        the remaining starts are skipped (recorded in the options).

    Returns
    -------
    DesignResult
        ``gamma_certified`` recomputed from the final K (dense BBBS).
    """
    if not (isinstance(k_max, (int, float)) and math.isfinite(k_max) and k_max > 0):
        raise ParameterError("k_max", k_max, "must be a finite number > 0")
    t0 = time.perf_counter()
    gmap = obj.gmap
    bounds = [(-k_max, k_max)] * gmap.p
    if starts is None:
        k0 = min(1.0, k_max)
        starts = [diagonal_start(gmap.n, gmap, k0, k0)]
    starts = [np.clip(np.asarray(s, dtype=float), -k_max, k_max) for s in starts]
    rng = np.random.default_rng(seed)
    for _ in range(n_random):
        starts.append(np.clip(starts[0] + 0.1 * k_max * rng.standard_normal(gmap.p), -k_max, k_max))
    history = []
    best_theta, best_val, iters = None, math.inf, 0
    sel = {"theta": None, "score": (math.inf,)}

    def consider(t):
        sc = select(gmap.K(t))
        sc = sc if isinstance(sc, tuple) else (sc,)
        if sc < sel["score"]:
            sel["theta"], sel["score"] = t.copy(), sc
    out_of_time = False
    for si, th0 in enumerate(starts):
        if out_of_time:
            break
        if obj.margin(obj.closed_loop(th0)[0]) >= 0:
            th0, m = _stabilise(obj, th0, bounds)
            if m >= 0:
                continue
        if hasattr(obj, "set_scale"):
            obj.set_scale(th0)
        state = {"it": 0, "f": math.inf}

        def fun(t):
            f, g = obj.value_grad(t)
            state["f"] = f
            return f, g

        def cb(t):
            state["it"] += 1
            if select is not None:
                consider(t)
            history.append(HistoryEntry(state["it"], f"{getattr(obj, 'history_step', 'lbfgs')}-start{si}", math.nan,
                                        float(state["f"]), time.perf_counter() - t0))
            if progress is not None:
                progress(si, state["it"], float(state["f"]))
            if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
                raise StopIteration

        res = scipy.optimize.minimize(fun, th0, jac=True, method="L-BFGS-B", bounds=bounds, callback=cb,
                                      options={"maxiter": maxiter, "gtol": gtol, "ftol": 1e-12})
        iters += state["it"]
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            out_of_time = True
        if select is not None:
            consider(res.x)
        val = obj.certify(res.x, method=obj.method, tol=obj.tol)
        if val < best_val:
            best_theta, best_val = res.x.copy(), val
    wall = time.perf_counter() - t0
    if best_theta is None:
        K = gmap.K(starts[0])
        return DesignResult(K=K, method=method_name, gamma_certified=math.inf, iterations=iters, history=history,
                            wall_time_s=wall, converged=False, message="no start could be stabilised")
    selected = "lowest objective value"
    if select is not None and sel["theta"] is not None and math.isfinite(sel["score"][0]):
        best_theta, selected = sel["theta"], f"criterion (score {sel['score']})"
    gamma = obj.certify(best_theta)
    K = gmap.K(best_theta)
    opts = {"k_max": float(k_max), "n_starts": len(starts), "seed": int(seed), "maxiter": int(maxiter),
            "gtol": gtol, "search_norm": obj.method, "search_tol": obj.tol, "certify_norm": "bbbs",
            "certify_tol": 1e-9, "dt": obj.dt, "delay": gmap.delay, "n_free": int(gmap.p),
            "evaluations": int(obj.evaluations), "selected_by": selected, "max_seconds": max_seconds,
            "stopped_by_time_limit": out_of_time}
    opts.update(extra_options or {})
    return DesignResult(K=K, method=method_name, gamma_certified=float(gamma), iterations=iters, history=history,
                        wall_time_s=wall, options=opts, converged=math.isfinite(gamma))
