"""The K-step of the BMI (10): fix P, minimise gamma over K with a given pattern.

:func:`kstep` is an SDP over the free entries of K only. Rows of K that are not constrained to
S are *eliminated exactly* (projection lemma: with ``N`` a basis of ker U_u, the LMI is solvable
in the free rows iff ``N' M N < 0`` and ``gamma > sigma_max(D11)``), and recovered afterwards by
completing the square. With every row free the K-step is a generalised eigenvalue problem (no
solver). The constrained rows are solved by the structured solver
(:func:`synthesis.lowrank.lowrank_sdp`) or by cvxpy in the Constants / Variables / Objective /
Constraints layout of dkpy's ``HinfSynLmi`` (:func:`synthesis.sdp.solve_sdp`): the paths of
:data:`_KSTEP_PATHS`.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np
import scipy.linalg
import scipy.sparse

from common.errors import InfeasibleError, ParameterError, SolverError
from synthesis import lowrank
from synthesis.bmi import DEFAULT_MARGIN, bmi_layout, check_shape, check_trust, gamma_min_affine, lmi_gamma
from synthesis.bmi import sigma_max, sym
from synthesis.sdp import SOLVERS, choose_solver, solve_sdp
from synthesis.structure import structure_mask

__all__ = ["kstep", "row_masks"]


def row_masks(mask_rows, n: int):
    """The pattern of K in which only the rows in ``mask_rows`` (0-based) are constrained to S.

    Returns
    -------
    ndarray of bool, shape (n, 2n)
        True where K may be non-zero.
    """
    m = np.ones((n, 2 * n), dtype=bool)
    s = structure_mask(n)
    for i in mask_rows:
        m[i] = s[i]
    return m


def _completion_terms(plant, P, gamma):
    """R, L of the quadratic matrix inequality ``c + K'L + L'K + K'RK < 0`` at fixed (P, gamma)."""
    B1, B2, C1, D11, D12 = plant.B1, plant.B2, plant.C1, plant.D11, plant.D12
    nw, nz, m = B1.shape[1], C1.shape[0], B2.shape[1]
    H = np.block([[-gamma * np.eye(nw), D11.T], [D11, -gamma * np.eye(nz)]])
    Hn = -np.linalg.inv(H)
    Z0 = np.hstack([P @ B1, C1.T])
    E = np.hstack([np.zeros((m, nw)), D12.T])
    return E @ Hn @ E.T, B2.T @ P + E @ Hn @ Z0.T



def _equilibrated(A0, B0, N, U_cons, n):
    """The K-step LMI after the congruence D (.) D, D = diag(|A0_ii| + B0_ii)^-1/2.

    The congruence keeps the feasible set in (theta, gamma) and brings the entries of P (up to
    1e5 here) to O(1). Returns ``(A0s, B0s, Ub, Vb)`` with the LMI
    ``A0s - gamma B0s + Ub Ks Vb' + Vb Ks' Ub'``, Ks the constrained rows of K.
    """
    scale = 1.0 / np.sqrt(np.abs(np.diag(A0)) + np.diag(B0) + 1e-300)
    A0s = scale[:, None] * A0 * scale[None, :]
    B0s = scale[:, None] * B0 * scale[None, :]
    Ub = scale[:, None] * (N.T @ U_cons.T)              # (n_lmi, constrained rows)
    Vb = (N[:n] * scale[None, :]).T                     # (n_lmi, n)
    return A0s, B0s, Ub, Vb


@dataclasses.dataclass(frozen=True)
class _KStepLMI:
    """The K-step's LMI at fixed P, with the unconstrained rows of K eliminated.

    The decision variables are theta (the free entries of the constrained rows, in the order
    of ``entry_rows``, ``entry_cols``) and gamma; the LMI is
    ``N' (Psi0 + gamma J + sym(U_c' K_c V)) N <= -margin I`` (K_c the constrained rows), i.e.
    ``A0s - gamma B0s + Ub K_c Vb' + Vb K_c' Ub' <= -margin I`` after :func:`_equilibrated`.

    Attributes
    ----------
    n_states, n_inputs : int
        n and m of the plant (K has shape (m, n)).
    free_rows, constrained_rows : ndarray of int
        Rows of K that are all free (eliminated) and those that are not.
    entry_rows, entry_cols : ndarray of int, shape (n_theta,)
        Free entries of ``K[constrained_rows]`` (row index within constrained_rows).
    A0, B0 : ndarray, shape (n_lmi, n_lmi)
        ``N' Psi0 N`` and ``N' (-J) N``, N a basis of ker U[free_rows] (identity without free rows).
    A0s, B0s, Ub, Vb : ndarray
        The equilibrated LMI (:func:`_equilibrated`); None without constrained rows.
    gamma_floor : float or None
        ``sigma_max(D11)``, the bound gamma must exceed once rows are eliminated; None otherwise.
    trust_center : ndarray, shape (n_theta,), or None
        K_ref at the free entries (trust region of problem (12)).
    trust : float or None
        Trust radius, entrywise.
    """

    n_states: int
    n_inputs: int
    free_rows: np.ndarray
    constrained_rows: np.ndarray
    entry_rows: np.ndarray
    entry_cols: np.ndarray
    A0: np.ndarray
    B0: np.ndarray
    A0s: np.ndarray | None
    B0s: np.ndarray | None
    Ub: np.ndarray | None
    Vb: np.ndarray | None
    gamma_floor: float | None
    trust_center: np.ndarray | None
    trust: float | None

    @property
    def n_lmi(self) -> int:
        return int(self.A0.shape[0])

    @property
    def n_theta(self) -> int:
        return int(self.entry_rows.size)

    @property
    def n_lin(self) -> int:
        return 0 if self.trust is None else 2 * self.n_theta


@dataclasses.dataclass(frozen=True)
class _KStepOptions:
    """The solver choices of one :func:`kstep` call (its arguments of the same names)."""

    solver: str
    margin: float
    budget: float | None
    solver_options: dict | None


def _check_kstep_inputs(plant, P, mask, K_ref, trust, solver, margin):
    """The boundary of :func:`kstep`: every argument's shape and value, named in the message.

    Returns ``(P, mask, K_ref)`` as float / bool arrays (P symmetrised).
    """
    n, m = plant.A.shape[0], plant.B2.shape[1]
    if solver not in SOLVERS:
        raise ParameterError("solver", solver, f"must be one of {', '.join(SOLVERS)}")
    if isinstance(margin, bool) or not isinstance(margin, (int, float, np.floating)) or not (0 <= margin < np.inf):
        raise ParameterError("margin", margin, "must be a finite number >= 0")
    P = np.asarray(P, float)
    check_shape("P", P, (n, n))
    mask = np.asarray(mask, dtype=bool)
    check_shape("mask", mask, (m, n))
    if trust is not None:
        check_trust(trust)
        if K_ref is None:
            raise ParameterError("trust", trust, "a trust region needs K_ref (the center), shape "
                                                 f"({m}, {n})")
        K_ref = np.asarray(K_ref, float)
        check_shape("K_ref", K_ref, (m, n))
        if mask.all(axis=1).any():
            raise ParameterError("trust", trust, "a trust region needs every row of K constrained")
    return sym(P), mask, K_ref


def _kstep_lmi(plant, P, mask, K_ref, trust) -> _KStepLMI:
    """The K-step's LMI for validated inputs: rows eliminated (projection lemma), equilibrated."""
    A, B1, B2, C1, D11, D12 = plant.A, plant.B1, plant.B2, plant.C1, plant.D11, plant.D12
    n, nw, m, nz = A.shape[0], B1.shape[1], B2.shape[1], C1.shape[0]
    ntot = n + nw + nz
    free_rows = np.nonzero(mask.all(axis=1))[0]
    constrained_rows = np.nonzero(~mask.all(axis=1))[0]
    Psi0 = bmi_layout(P, A, B1, C1, D11, np.zeros((nw, nw)), np.zeros((nz, nz)))
    minus_J = np.zeros(ntot)
    minus_J[n:] = 1.0
    U = np.hstack([B2.T @ P, np.zeros((m, nw)), D12.T])
    N = scipy.linalg.null_space(U[free_rows]) if free_rows.size else np.eye(ntot)
    A0 = sym(N.T @ Psi0 @ N)
    B0 = sym(N.T @ (minus_J[:, None] * N))
    entry_rows, entry_cols = np.nonzero(mask[constrained_rows])
    A0s = B0s = Ub = Vb = None
    if constrained_rows.size:
        A0s, B0s, Ub, Vb = _equilibrated(A0, B0, N, U[constrained_rows], n)
    trust_center = None if trust is None else K_ref[constrained_rows][entry_rows, entry_cols]
    return _KStepLMI(n_states=n, n_inputs=m, free_rows=free_rows, constrained_rows=constrained_rows,
                     entry_rows=entry_rows, entry_cols=entry_cols, A0=A0, B0=B0, A0s=A0s, B0s=B0s, Ub=Ub,
                     Vb=Vb, gamma_floor=sigma_max(D11) if free_rows.size else None,
                     trust_center=trust_center, trust=trust)


def _kstep_eigen(problem, opts: _KStepOptions):
    """Every row free: the smallest gamma is a generalised eigenvalue (no solver).

    Returns ``(theta, gamma, gamma_completion, info)`` like every path of :data:`_KSTEP_PATHS`:
    theta (the constrained rows' free entries) is empty here, gamma_completion the gamma,
    slightly above the infimum, at which the eliminated rows are recovered.
    """
    gamma = max(gamma_min_affine(problem.A0, problem.B0), problem.gamma_floor)
    if not np.isfinite(gamma):
        raise InfeasibleError("K-step: no K makes (10) feasible with this P (ker B2'P not dissipative)")
    info = {"solver": "eigen", "n_vars": 1, "status": "optimal"}
    return np.zeros(0), gamma, gamma * (1.0 + 1e-9) + opts.margin, info


def _kstep_lowrank_path(problem, opts: _KStepOptions):
    """The constrained rows by :func:`synthesis.lowrank.lowrank_sdp` (linear constraints as rows of G_lin)."""
    n_theta = problem.n_theta
    G_lin, h_lin = [], []
    if problem.gamma_floor is not None:                  # gamma >= sigma_max(D11) + margin
        G_lin.append(np.concatenate([np.zeros(n_theta), [-1.0]])[None, :])
        h_lin.append([-(problem.gamma_floor + opts.margin)])
    if problem.trust is not None:                        # |theta - ref| <= trust, entrywise
        E = np.hstack([np.eye(n_theta), np.zeros((n_theta, 1))])
        G_lin += [E, -E]
        h_lin += [problem.trust + problem.trust_center, problem.trust - problem.trust_center]
    G_lin = np.vstack(G_lin) if G_lin else None
    h_lin = np.concatenate(h_lin) if h_lin else None
    theta, gamma, info = lowrank.lowrank_sdp(problem.A0s, problem.B0s, problem.Ub, problem.Vb, problem.entry_rows,
                                        problem.entry_cols, opts.margin, G_lin, h_lin)
    info["n_vars"] = n_theta + 1
    return theta, gamma, gamma, info


def _kstep_cvxpy_path(problem, opts: _KStepOptions):
    """The constrained rows as a cvxpy SDP, solved by :func:`synthesis.sdp.solve_sdp` (the solver chain
    of :func:`synthesis.sdp.choose_solver`)."""
    import cvxpy as cp      # heavy (about 1 s): only this path needs it
    n, n_theta, n_lmi = problem.n_states, problem.n_theta, problem.n_lmi
    n_cons = problem.constrained_rows.size
    solvers = choose_solver("auto" if opts.solver == "lowrank" else opts.solver, n_lmi, n_theta + 1, problem.n_lin)
    # Variables: the free entries of the constrained rows, and gamma
    theta = cp.Variable(n_theta)
    gamma = cp.Variable()
    # K_c = sum_k theta_k e_{rows_k} e_{cols_k}': D N' U_c' K_c V N D = Ub K_c Vb'
    flat = problem.entry_rows * n + problem.entry_cols
    sel = scipy.sparse.csr_matrix((np.ones(n_theta), (flat, np.arange(n_theta))), shape=(n_cons * n, n_theta))
    K_cons = cp.reshape(sel @ theta, (n_cons, n), order="C")
    Z = problem.Ub @ K_cons @ problem.Vb.T
    # Objective
    objective = cp.Minimize(gamma)
    # Constraints (the LMI written symmetric: Z + Z')
    LMI = problem.A0s - gamma * problem.B0s + Z + Z.T
    constraints = [LMI << -opts.margin * np.eye(n_lmi)]
    if problem.gamma_floor is not None:
        constraints.append(gamma >= problem.gamma_floor + opts.margin)
    if problem.trust is not None:
        center, radius = problem.trust_center, problem.trust
        constraints += [theta - center <= radius, center - theta <= radius]
    prob = cp.Problem(objective, constraints)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        info = solve_sdp(prob, solvers, "K-step SDP", n_lmi, n_theta + 1, problem.n_lin, opts.budget,
                      opts.solver_options)
    info["n_vars"] = n_theta + 1
    gamma_val = float(gamma.value)
    return np.asarray(theta.value, float), gamma_val, gamma_val, info


#: The K-step's solution paths; :func:`_kstep_path` picks one.
_KSTEP_PATHS = {"eigen": _kstep_eigen, "lowrank": _kstep_lowrank_path, "cvxpy": _kstep_cvxpy_path}


def _kstep_path(problem: _KStepLMI, solver: str) -> str:
    """Which entry of :data:`_KSTEP_PATHS` solves this K-step first."""
    if problem.constrained_rows.size == 0:
        return "eigen"
    if solver in ("lowrank", "auto"):
        return "lowrank"
    return "cvxpy"


def _kstep_gain(plant, P, problem: _KStepLMI, theta, gamma_completion):
    """K from theta (constrained rows) and the eliminated rows' completed square at gamma_completion."""
    K = np.zeros((problem.n_inputs, problem.n_states))
    cons, free = problem.constrained_rows, problem.free_rows
    if cons.size:
        K_cons = np.zeros((cons.size, problem.n_states))
        K_cons[problem.entry_rows, problem.entry_cols] = theta
        K[cons] = K_cons
    if free.size:
        # the eliminated rows: the matrix minimiser of the completed square
        R, L = _completion_terms(plant, P, gamma_completion)
        rhs = L[free]
        if cons.size:
            rhs = rhs + R[np.ix_(free, cons)] @ K[cons]
        K[free] = -np.linalg.solve(R[np.ix_(free, free)], rhs)
    return K


def _kstep_solve(plant, P, problem, path: str, opts: _KStepOptions):
    """One path of :data:`_KSTEP_PATHS`, the gain, and the exact LMI bound of (P, K)."""
    theta, gamma, gamma_completion, info = _KSTEP_PATHS[path](problem, opts)
    K = _kstep_gain(plant, P, problem, theta, gamma_completion)
    info["gamma_lmi"] = lmi_gamma(plant, P, K)
    if not np.isfinite(info["gamma_lmi"]):
        raise SolverError(f"K-step: {info['solver']} returned ({info['status']}) a K for which (10) fails")
    return K, gamma, info


def kstep(plant, P, mask, *, K_ref=None, trust: float | None = None, solver: str = "auto",
          margin: float = DEFAULT_MARGIN, budget: float | None = None,
          solver_options: dict | None = None) -> tuple:
    """The K-step: minimise gamma over K with pattern ``mask`` subject to (10), P fixed.

    Rows of ``mask`` that are all True (unconstrained) are eliminated exactly (projection
    lemma) and recovered by completing the square; the SDP runs over the free entries of
    the constrained rows and gamma only. With every row unconstrained no solver is called
    (path "eigen"). Otherwise ``solver="lowrank"`` is the structured solver
    :func:`synthesis.lowrank.lowrank_sdp` alone; ``"auto"`` tries it first and, if it fails or its K
    fails the exact check, the cvxpy chain of :func:`choose_solver`; any other name is that
    cvxpy solver alone.

    Parameters
    ----------
    plant : RegulatorPlant
    P : ndarray, shape (n, n), positive definite
    mask : ndarray of bool, shape (m, n)
        Where K may be non-zero (e.g. :func:`synthesis.structure.structure_mask`).
    K_ref, trust : optional
        Trust region of problem (12): ``|K - K_ref|_ij <= trust`` on every free entry
        (entrywise L-infinity norm). Only for masks without unconstrained rows; K_ref of
        shape (m, n).
    solver : str
        One of :data:`SOLVERS`.
    margin : float
        Strictness margin, >= 0: ``N' M N <= -margin I`` and ``gamma >= sigma_max(D11) + margin``.
    budget : float, optional
        Memory budget of a cvxpy solve, bytes (default :func:`memory_budget`).
    solver_options : dict, optional
        Passed to a single named cvxpy solver.

    Returns
    -------
    K : ndarray, shape (m, n)
        Zero outside ``mask``.
    gamma : float
        The step's optimal gamma (solver value, or the exact eigenvalue when no solver ran).
    info : dict
        Solver diagnostics, ``gamma_lmi`` (:func:`lmi_gamma` of the returned K with P),
        ``n_vars``, ``n_lmi``, ``free_rows``, ``time_s``; ``solvers_failed`` lists the
        failures that led to the solver that answered.
    """
    t0 = time.perf_counter()
    P, mask, K_ref = _check_kstep_inputs(plant, P, mask, K_ref, trust, solver, margin)
    problem = _kstep_lmi(plant, P, mask, K_ref, trust)
    opts = _KStepOptions(solver=solver, margin=margin, budget=budget, solver_options=solver_options)
    path = _kstep_path(problem, solver)
    try:
        K, gamma, info = _kstep_solve(plant, P, problem, path, opts)
    except SolverError as e:
        if not (path == "lowrank" and solver == "auto"):
            raise
        # the structured solver failed or its point failed the exact check: the generic chain decides
        K, gamma, info = _kstep_solve(plant, P, problem, "cvxpy", opts)
        info["solvers_failed"] = [str(e)] + list(info.get("solvers_failed", []))
    info.update({"free_rows": int(problem.free_rows.size), "n_lmi": problem.n_lmi,
                 "time_s": time.perf_counter() - t0})
    return K, gamma, info

