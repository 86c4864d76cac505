"""The centralised optimum: what any K (full, unbounded) can achieve, printed beside every design.

* Plants without feedthrough (``D11 = 0``, ``D12' D12 > 0``): gamma-bisection on
  the state-feedback H-infinity Riccati equation (continuous, or discrete for
  ZOH plants) with ``B = [B1 B2]`` and the indefinite weight
  ``R = diag(-gamma^2 I, D12' D12)``. A gamma is accepted only when the Riccati
  solution is stabilising and positive semidefinite *and* the central gain it
  yields is certified by :mod:`synthesis.hinf` to reach a norm below gamma, so
  the reported value is achieved (to the bisection tolerance) by an actual
  centralised K.
* The paper's plant (8) has ``sigma_max(D11) = 1``: every closed-loop norm is
  >= 1, and the infimum is exactly 1, approached only as the gains grow without
  bound (``K = -k [I, I]`` gives 1.010 at k = 100 and tends to 1). The bound is
  ``sigma_max(D11)``; :func:`lmi_lower_bound` (small N) checks it independently.
* :func:`lmi_lower_bound`: the convex LMI of the bounded-real lemma in
  ``Y = P^-1``, ``W = K Y`` through cvxpy and the solver chain of
  :func:`synthesis.sdp.choose_solver`, for small N (its dense SDP does not fit in
  memory at N = 40).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import scipy.linalg

from common.errors import ParameterError, SolverError, UnstableLoopWarning
from synthesis.hinf import hinf_norm
from synthesis.sampled import zoh_plant
from synthesis.sdp import choose_solver, solve_sdp

__all__ = ["LowerBound", "riccati_bound", "lmi_lower_bound", "lower_bound"]


@dataclasses.dataclass
class LowerBound:
    """Centralised optimum of a plant.

    Attributes
    ----------
    gamma : float
        The bound (infimum over every state feedback K).
    method : str
        ``riccati``, ``riccati-discrete``, ``feedthrough`` (sigma_max(D11)) or ``lmi``.
    K : ndarray or None
        A centralised gain achieving ``gamma_achieved`` (Riccati method).
    gamma_achieved : float
        Certified norm of that K (``>= gamma``, within the bisection tolerance).
    info : dict
        Solver diagnostics of the ``lmi`` method (solver, status, ``solvers_failed``); empty otherwise.
    """

    gamma: float
    method: str
    K: np.ndarray | None = None
    gamma_achieved: float = math.nan
    info: dict = dataclasses.field(default_factory=dict)


def _central_gain(A, B1, B2, C1, D12, gamma, dt):
    m1 = B1.shape[1]
    B = np.hstack([B1, B2])
    R = scipy.linalg.block_diag(-gamma ** 2 * np.eye(m1), D12.T @ D12)
    S = np.hstack([np.zeros((A.shape[0], m1)), C1.T @ D12])
    Q = C1.T @ C1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if dt is None:
            X = scipy.linalg.solve_continuous_are(A, B, Q, R, s=S)
            F = -np.linalg.solve(R, B.T @ X + S.T)
        else:
            X = scipy.linalg.solve_discrete_are(A, B, Q, R, s=S)
            F = -np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A + S.T)
    if not np.all(np.isfinite(X)):
        raise np.linalg.LinAlgError("non-finite Riccati solution")
    X = 0.5 * (X + X.T)
    if np.linalg.eigvalsh(X).min() < -1e-8 * max(1.0, np.abs(X).max()):
        raise np.linalg.LinAlgError("Riccati solution is not positive semidefinite")
    return F[m1:]


def _achieves(A, B1, B2, C1, D11, D12, gamma, dt):
    try:
        K = _central_gain(A, B1, B2, C1, D12, gamma, dt)
    except (np.linalg.LinAlgError, ValueError):
        return None, math.inf
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnstableLoopWarning)
        g = hinf_norm(A + B2 @ K, B1, C1 + D12 @ K, D11, dt=dt, tol=1e-8)
    return (K, g) if g < gamma else (None, g)


def riccati_bound(A, B1, B2, C1, D11, D12, *, dt=None, rtol=1e-4, gamma_hi=None) -> LowerBound:
    """Centralised state-feedback optimum by gamma-bisection (``D11 = 0`` required).

    Parameters
    ----------
    A, B1, B2, C1, D11, D12 : ndarray
        Continuous plant, or discrete (``dt`` given, s).
    rtol : float
        Relative width of the final bisection bracket.
    gamma_hi : float, optional
        A gamma known to be achievable (e.g. the norm of a structured design).
    """
    if np.abs(D11).max(initial=0.0) != 0.0:
        raise ParameterError("D11", "non-zero", "the Riccati bound needs a plant without feedthrough")
    if np.linalg.matrix_rank(D12) < D12.shape[1]:
        raise ParameterError("D12", "rank-deficient", "the Riccati bound needs a weight on every effort (wu > 0)")
    lo = 0.0
    hi = gamma_hi if gamma_hi is not None and math.isfinite(gamma_hi) else 1.0
    Kbest, gbest = None, math.inf
    for _ in range(60):
        K, g = _achieves(A, B1, B2, C1, D11, D12, hi, dt)
        if K is not None:
            Kbest, gbest = K, g
            break
        lo, hi = hi, 2.0 * hi
    else:
        raise SolverError("Riccati bisection found no achievable gamma below 2^60")
    hi = min(hi, gbest * (1 + 1e-9))
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        K, g = _achieves(A, B1, B2, C1, D11, D12, mid, dt)
        if K is not None:
            Kbest, gbest = K, g
            hi = min(mid, g * (1 + 1e-9))
        else:
            lo = mid
    return LowerBound(gamma=float(lo if lo > 0 else hi), method="riccati" if dt is None else "riccati-discrete",
                      K=Kbest, gamma_achieved=float(gbest))


def lmi_lower_bound(plant, *, solver: str = "auto", eps: float = 1e-7,
                    budget: float | None = None) -> LowerBound:
    """Convex bounded-real LMI over every K: minimise gamma over ``Y > 0, W`` (K = W Y^-1).

    ``[[A Y + Y A' + B2 W + W' B2', B1, (C1 Y + D12 W)'], [B1', -g I, D11'], [C1 Y + D12 W, D11, -g I]] < 0``.
    For small N only (dense SDP of size 2N + nw + nz).

    Parameters
    ----------
    plant : RegulatorPlant
    solver : str
        One of :data:`synthesis.sdp.SOLVERS` except ``"lowrank"``. ``"auto"`` is the chain of
        :func:`synthesis.sdp.choose_solver` (CVXOPT, Clarabel where it fits, SCS): the next
        solver answers when one fails. On the paper's plant the infimum (1) is approached only as
        K grows without bound, and whether Clarabel stops with a numerical error there depends
        on the processor's BLAS kernel.
    eps : float
        Margin of the strict inequalities.
    budget : float, optional
        Memory budget of a solve, bytes (default :func:`synthesis.sdp.memory_budget`).

    Returns
    -------
    LowerBound
        ``method="lmi"``; ``info`` has the solver that answered, its status and
        ``solvers_failed``.

    Raises
    ------
    SolverError
        Every solver of the chain failed; the message names each solver and its status.
    """
    import cvxpy as cp      # heavy (about 1 s): only this bound needs it

    if solver == "lowrank":
        raise ParameterError("solver", solver, "the structured K-step solver does not solve this LMI; "
                                               "use auto or a cvxpy solver")
    A, B1, B2, C1, D11, D12 = plant.A, plant.B1, plant.B2, plant.C1, plant.D11, plant.D12
    n, nw, m, nz = A.shape[0], B1.shape[1], B2.shape[1], C1.shape[0]
    k = n + nw + nz
    n_vars = n * (n + 1) // 2 + m * n + 1
    solvers = choose_solver(solver, k, n_vars)
    # Variables
    Y = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((m, n))
    g = cp.Variable()
    # Constraints (the LMI written symmetric)
    M11 = A @ Y + Y @ A.T + B2 @ W + W.T @ B2.T
    M31 = C1 @ Y + D12 @ W
    M = cp.bmat([[M11, B1, M31.T], [B1.T, -g * np.eye(nw), D11.T], [M31, D11, -g * np.eye(nz)]])
    Ms = 0.5 * (M + M.T)
    prob = cp.Problem(cp.Minimize(g), [Y >> eps * np.eye(n), Ms << -eps * np.eye(k)])
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        info = solve_sdp(prob, solvers, "LMI lower bound", k, n_vars, 0, budget)
    return LowerBound(gamma=float(g.value), method="lmi", info=info)


def lower_bound(plant, *, dt=None, gamma_hi=None) -> LowerBound:
    """The centralised optimum of ``plant`` (continuous, or its ZOH plant at period dt).

    Plants with feedthrough get ``sigma_max(D11)`` (exact for the paper's plant, see the module notes).
    """
    if np.abs(plant.D11).max(initial=0.0) != 0.0:
        return LowerBound(gamma=float(np.linalg.norm(plant.D11, 2)), method="feedthrough")
    if dt is None:
        return riccati_bound(plant.A, plant.B1, plant.B2, plant.C1, plant.D11, plant.D12, gamma_hi=gamma_hi)
    return riccati_bound(*zoh_plant(plant, dt), dt=dt, gamma_hi=gamma_hi)
