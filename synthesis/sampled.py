"""The loop the segment nodes actually run: zero-order hold at the control rate.

Checks (spectral radii, < 1 means stable):

* ``rho_zoh``: ``Ad + Bd K``, every term sampled at t_k;
* ``rho_delay``: the neighbours' terms one sample late,
  ``x_k+1 = Ad x_k + Bd (K_self x_k + K_nb x_k-1)``;
* ``rho_one_dead``: the worst over i of the loop where segment i is dead
  (``u_i = 0``, and its neighbours drop its terms: row and columns i of K1 and K2 zeroed).

Design: :func:`sampled_problem` builds the ZOH plant of a regulator plant
(``Ad, Bd = zoh(A, [B1 B2], dt)``, outputs sampled) for the discrete
H-infinity objective of :mod:`synthesis.nonsmooth`, optionally with the
one-sample neighbour delay.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from sim.beam import state_space
from sim.simulate import zoh
from sim.simulate import paper_initial_condition
from synthesis.nonsmooth import GainMap, HinfObjective, delay_augment
from synthesis.nonsmooth import PENALTY
from synthesis.structure import check_gain

__all__ = ["zoh_plant", "spectral_radius_zoh", "spectral_radius_delay", "spectral_radius_one_dead",
           "spectral_radii", "sampled_problem", "split_self_neighbours", "delay_closed_loop"]


def zoh_plant(plant, dt: float):
    """Discrete plant ``(Ad, B1d, B2d, C1, D11, D12)`` of a continuous regulator plant under ZOH."""
    nw = plant.B1.shape[1]
    Ad, Bd = zoh(plant.A, np.hstack([plant.B1, plant.B2]), dt)
    return Ad, Bd[:, :nw], Bd[:, nw:], plant.C1, plant.D11, plant.D12


def split_self_neighbours(K):
    """``(K_self, K_nb)``: the own-segment entries (diagonals of K1, K2) and the rest."""
    K = np.asarray(K, dtype=float)
    n = K.shape[0]
    own = np.zeros_like(K, dtype=bool)
    own[np.arange(n), np.arange(n)] = True
    own[np.arange(n), n + np.arange(n)] = True
    return np.where(own, K, 0.0), np.where(own, 0.0, K)


def _rho(M) -> float:
    return float(np.abs(np.linalg.eigvals(M)).max())


def _ad_bd(spec_or_ab, dt):
    if isinstance(spec_or_ab, tuple):
        return spec_or_ab
    A, B, _, _ = state_space(spec_or_ab)
    return zoh(A, B, dt)


def spectral_radius_zoh(spec, K, dt: float) -> float:
    """``rho(Ad + Bd K)``; ``spec`` is a ModelSpec or a tuple ``(Ad, Bd)``."""
    Ad, Bd = _ad_bd(spec, dt)
    return _rho(Ad + Bd @ check_gain(K, mask=np.ones(np.shape(K), dtype=bool)))


def spectral_radius_delay(spec, K, dt: float) -> float:
    """Spectral radius with the neighbours' terms one sample late (state ``[x_k; x_k-1]``)."""
    Ad, Bd = _ad_bd(spec, dt)
    return _rho(delay_closed_loop(Ad, Bd, K))


def delay_closed_loop(Ad, Bd, K):
    """The loop with the neighbours' terms one sample late, shape (4N, 4N), state ``[x_k; x_k-1]``
    (:func:`synthesis.nonsmooth.delay_augment` with ``[K_self, K_nb]``)."""
    A2, B2 = delay_augment(Ad, Bd)
    return A2 + B2 @ np.hstack(split_self_neighbours(K))


def spectral_radius_one_dead(spec, K, dt: float):
    """Worst spectral radius over one dead segment without fallback rows, and which segment (1-based).

    The dead segment's row and its state's columns are zeroed: the neighbours keep their nominal
    rows with the lost terms dropped (a format-1 gain set); the loops with the fallback rows in
    force are :mod:`synthesis.scenarios`'.
    """
    Ad, Bd = _ad_bd(spec, dt)
    K = np.asarray(K, dtype=float)
    n = K.shape[0]
    worst, which = -math.inf, 0
    for i in range(n):
        Ki = K.copy()
        Ki[i, :] = 0.0
        Ki[:, i] = 0.0
        Ki[:, n + i] = 0.0
        r = _rho(Ad + Bd @ Ki)
        if r > worst:
            worst, which = r, i + 1
    return worst, which


def spectral_radii(spec, K, dt: float) -> dict:
    """The three checks of the report: ``spectral_radius_zoh``, ``..._zoh_delay`` and
    ``spectral_radius_one_dead_no_fallback_rows`` (with ``one_dead_no_fallback_rows_worst_segment``)."""
    ab = _ad_bd(spec, dt)
    dead, which = spectral_radius_one_dead(ab, K, dt)
    return {"spectral_radius_zoh": spectral_radius_zoh(ab, K, dt),
            "spectral_radius_zoh_delay": spectral_radius_delay(ab, K, dt),
            "spectral_radius_one_dead_no_fallback_rows": dead, "one_dead_no_fallback_rows_worst_segment": which}


def sampled_problem(plant, dt: float, *, mask=None, delay: bool = False, method: str = "slycot",
                    tol: float = 1e-7) -> HinfObjective:
    """Discrete H-infinity objective of ``plant`` under ZOH at period dt (s)."""
    Ad, B1d, B2d, C1, D11, D12 = zoh_plant(plant, dt)
    gmap = GainMap(plant.spec.n, mask, delay=delay)
    return HinfObjective(Ad, B1d, B2d, C1, D11, D12, gmap, dt=dt, method=method, tol=tol)


class SettlingObjective:
    """Time-weighted quadratic cost of the ZOH loop: a smooth surrogate of the tip settling time.

    ``J(K) = sum_k k (x_k' Q x_k + u_k' R u_k)`` for ``x_k+1 = (Ad + Bd K) x_k`` from
    ``X0 = x0 x0' + eps I / (2N)`` (x0 the initial condition (14)); the ``eps`` term makes J
    finite only for a loop in which every mode decays. ``Q = q_tip e_tip e_tip' + q_w I_w / N
    + q_v I_v / N``, ``R = r I``. With ``P0 = A' P0 A + Q_K`` (``Q_K = Q + K' R K``),
    ``P1 = A' P1 A + A' P0 A``: ``J = tr(P1 X0)`` and, with ``S1 = A S1 A' + X0``,
    ``S2 = A S2 A' + A S1 A'``::

        dJ/dK = 2 Bd' ((P1 + P0) A S1 + P0 A S2) + 2 R K S2

    (four discrete Lyapunov equations per evaluation). Same interface as
    :class:`synthesis.nonsmooth.HinfObjective`, so :func:`synthesis.nonsmooth.minimise` drives it.
    """

    def __init__(self, spec, dt: float, gmap: GainMap, *, q_tip=1.0, q_w=1.0, q_v=0.01, r=1e-4, eps=1e-3):
        A, B, _, _ = state_space(spec)
        Ad, Bd = zoh(A, B, dt)
        n = spec.n
        nx = 2 * n
        Q = np.zeros((nx, nx))
        Q[n - 1, n - 1] += q_tip
        Q[np.arange(n), np.arange(n)] += q_w / n
        Q[n + np.arange(n), n + np.arange(n)] += q_v / n
        x0 = paper_initial_condition(spec)
        X0 = np.outer(x0, x0) + eps * np.eye(nx) / nx
        if gmap.delay:
            Z = np.zeros((nx, nx))
            Ad, Bd = delay_augment(Ad, Bd)
            Q = scipy.linalg.block_diag(Q, Z)
            X0 = np.block([[X0, X0], [X0, X0]])
        self.A, self.B2, self.Q, self.X0 = Ad, Bd, Q, X0
        self.R = r * np.eye(n)
        self.gmap, self.dt, self.method, self.tol = gmap, dt, "lyapunov", 0.0
        #: History entries of this objective hold the settling cost J and J / J(start), not a gamma.
        self.history_step = "settle-cost"
        self.weights = {"q_tip": q_tip, "q_w": q_w, "q_v": q_v, "r": r, "eps": eps}
        self.evaluations = 0
        self.scale = 1.0

    def set_scale(self, theta):
        """Normalise J by its value at a (stable) start, so that the penalty dominates."""
        J = self.certify(theta)
        self.scale = J if math.isfinite(J) and J > 0 else 1.0

    def history_fields(self, value: float) -> dict:
        """J of the iterate (one scale for every start) and J / J(start); inf where the iterate was
        penalised as unstable."""
        if value >= PENALTY:
            return {"settling_cost": math.inf, "settling_cost_ratio": math.inf}
        return {"settling_cost": value * self.scale, "settling_cost_ratio": value}

    def closed_loop(self, theta):
        Ka = self.gmap.Kaug(theta)
        return self.A + self.B2 @ Ka, None, None, None

    def margin(self, Acl) -> float:
        return float(np.abs(np.linalg.eigvals(Acl)).max() - 1.0)

    margin_grad = HinfObjective.margin_grad

    def _cost(self, theta, grad=True):
        J, G = self.cost_of_gain(self.gmap.Kaug(theta), grad)
        return J, (None if G is None else self.gmap.grad(G))

    def cost_of_gain(self, Ka, grad=True, A=None):
        """``J`` and ``dJ/dKa`` (shape of Ka) for the loop ``A + B2 Ka`` (``A``: the loop matrix
        itself if given, e.g. a degraded loop with the same Ka; default ``self.A + self.B2 Ka``)."""
        A = self.A + self.B2 @ Ka if A is None else A
        QK = self.Q + Ka.T @ self.R @ Ka
        lyap = _stein_solver(A)
        P0 = lyap(QK, True)
        P1 = lyap(A.T @ P0 @ A, True)
        J = float(np.sum(P1 * self.X0))
        if not grad:
            return J, None
        S1 = lyap(self.X0, False)
        S2 = lyap(A @ S1 @ A.T, False)
        G = 2.0 * self.B2.T @ ((P1 + P0) @ A @ S1 + P0 @ A @ S2) + 2.0 * self.R @ Ka @ S2
        return J, G

    def value_grad(self, theta):
        self.evaluations += 1
        Acl = self.closed_loop(theta)[0]
        if self.margin(Acl) >= -1e-9:
            m, g = self.margin_grad(theta)
            return PENALTY * (1.0 + max(m, 0.0)), PENALTY * g
        J, g = self._cost(theta)
        if not math.isfinite(J) or J < 0:
            m, g = self.margin_grad(theta)
            return PENALTY * (1.0 + max(m, 0.0)), PENALTY * g
        return J / self.scale, g / self.scale

    def certify(self, theta, method=None, tol=None):
        """The cost J itself (not normalised), inf if the loop is unstable."""
        Acl = self.closed_loop(theta)[0]
        if self.margin(Acl) >= 0:
            return math.inf
        return self._cost(theta, grad=False)[0]


def _stein_solver(A):
    """Solver of ``X = M X M' + Q`` for ``M = A`` or ``M = A'`` (A stable), sharing one factorisation.

    With ``A = V diag(l) V^-1`` (well conditioned V) the solution is
    ``X = V Y V'`` with ``Y_ij = (V^-1 Q V^-T)_ij / (1 - l_i l_j)``: four equations per
    evaluation then cost a few matrix products instead of four Schur decompositions.
    Falls back to ``scipy.linalg.solve_discrete_lyapunov`` when V is ill conditioned.
    """
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) > 1e6:
        def solve(Q, transpose):
            M = A.T if transpose else A
            return scipy.linalg.solve_discrete_lyapunov(M, Q, method="bilinear")
        return solve
    W = np.linalg.inv(V)
    den = 1.0 - lam[:, None] * lam[None, :]

    def solve(Q, transpose):
        L, R = (W.T, V.T) if transpose else (V, W)      # M = L diag(lam) R, R L = I
        Y = (R @ Q @ R.T) / den
        X = (L @ Y @ L.T).real
        return 0.5 * (X + X.T)
    return solve
