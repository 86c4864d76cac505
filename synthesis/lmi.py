"""LMI building blocks of the paper's BMI (10) and their exact fast reformulations.

The BMI (10) of the regulator plant, for u = K x, is ``M(P, K, gamma) < 0`` with::

    M = [[Acl' P + P Acl,  P B1,     Ccl'   ],
         [B1' P,           -gamma I, D11'   ],
         [Ccl,             D11,      -gamma I]],   Acl = A + B2 K,  Ccl = C1 + D12 K.

It is affine in (K, gamma) for fixed P and in (P, gamma) for fixed K, so::

    M = Psi0(P) + gamma J + sym(U(P)' K V),
    J = -diag(0_n, I_nw, I_nz),   U = [B2' P, 0, D12'],   V = [I_n, 0, 0].

What is here (each solver call in the Constants / Variables / Objective /
Constraints layout of dkpy's ``HinfSynLmi``; the solver status is checked every
time, :class:`common.errors.InfeasibleError` / :class:`common.errors.SolverError`
otherwise, and a diagnostics dict is returned):

* :func:`lmi_gamma` -- the exact smallest gamma for which (10) holds with given
  (P, K): a Schur complement and one symmetric eigenvalue problem, no solver.
  This is "the LMI bound of an iterate" every history entry reports.
* :func:`pstep_bounded_real` -- the P-step "fix K, minimise gamma over P" in
  closed form. By the bounded-real lemma its infimum is ``||T_zw(K)||_inf``;
  P comes from the H-infinity Riccati equation at ``gamma = (1 + delta) ||T||``
  (``X = gamma P`` is the stabilising solution of the unscaled bounded-real ARE).
* :func:`pstep_sdp` -- the same P-step as the literal SDP (and, with a trust
  region, problem (13) of Algorithm 3).
* :func:`kstep` -- the K-step "fix P, minimise gamma over K" as an SDP over the
  free entries of K only. Rows of K that are not constrained to S are
  *eliminated exactly* (projection lemma: with ``N`` a basis of ker U_u, the
  LMI is solvable in the free rows iff ``N' M N < 0`` and ``gamma >
  sigma_max(D11)``), and recovered afterwards by completing the square. With
  every row free the K-step is a generalised eigenvalue problem (no solver).
* :func:`controllability_p0` -- a solution of LMI (11) ``A'P + PA - BB' < 0``,
  ``P > 0``, in closed form around the beam's energy matrix, or by SDP.
* :func:`estimate_memory` -- bytes a solver will need for an LMI of a given size;
  every solver call refuses with :class:`common.errors.MemoryBudgetError` stating
  the estimate when it does not fit.

Strict inequalities are imposed with an explicit margin ``M <= -margin * I``
(an identity matrix: a scalar on the right of ``<<`` would broadcast to every
entry in cvxpy).
"""

from __future__ import annotations

import dataclasses
import os
import time
import warnings

import math

import numpy as np
import scipy.linalg
import scipy.sparse

from common.errors import InfeasibleError, MemoryBudgetError, ParameterError, SolverError

__all__ = ["SOLVERS", "bmi_matrix", "gamma_min_affine", "lmi_gamma", "pstep_bounded_real",
           "pstep_sdp", "kstep", "controllability_p0", "estimate_memory", "memory_budget",
           "choose_solver", "row_masks", "DEFAULT_MARGIN"]

#: Solver names accepted by every function here (cvxpy spelling); "auto" picks one by size.
SOLVERS = ("auto", "lowrank", "CLARABEL", "CVXOPT", "SCS", "SDPA", "MOSEK")
#: Margin of the strict LMIs, M <= -margin I.
DEFAULT_MARGIN = 1e-7
#: Clarabel forms a dense (s x s) block, s = n(n+1)/2, per n x n PSD cone; measured: the
#: 240 x 240 cone (s = 28920) took about 16 GB, i.e. about 2.4 x 8 s^2 bytes.
_CLARABEL_FACTOR = 2.4
#: "auto" tries Clarabel (after CVXOPT) only below this estimate.
_AUTO_CLARABEL_BYTES = 1.5e9


# --------------------------------------------------------------------------- memory

def memory_budget() -> float:
    """Bytes a solver call may use: ``SOFTARM_MEMORY_BUDGET`` (bytes) or 60 % of MemAvailable."""
    env = os.environ.get("SOFTARM_MEMORY_BUDGET")
    if env:
        return float(env)
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return 0.6 * float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return 4e9


def estimate_memory(solver: str, n_lmi: int, n_vars: int, n_lin: int = 0) -> float:
    """Estimated peak bytes of one interior-point (or SCS) solve of an LMI problem.

    Parameters
    ----------
    solver : str
        Solver name (cvxpy spelling).
    n_lmi : int
        Order of the (largest) LMI block.
    n_vars : int
        Number of scalar decision variables.
    n_lin : int
        Number of scalar linear inequalities.

    Returns
    -------
    float
        Bytes. Models: Clarabel ``2.4 * 8 * s^2`` with ``s = n(n+1)/2`` (its dense
        cone block, calibrated on the 16 GB observed at n = 240); CVXOPT and
        MOSEK/SDPA the scaled constraint matrix (``n^2`` rows by m variables, twice)
        plus the ``m x m`` Schur complement; SCS the sparse data and iterates.
    """
    s = n_lmi * (n_lmi + 1) / 2.0
    m = n_vars
    if solver == "CLARABEL":
        return _CLARABEL_FACTOR * 8.0 * s * s + 8.0 * 4 * (s + m + n_lin) ** 1.0 * 50
    if solver == "SCS":
        return 8.0 * (20 * s + 4 * m * n_lmi + 10 * (m + n_lin)) + 5e7
    # CVXOPT, MOSEK, SDPA: dense scaled G (n^2 x m) twice, Schur complement m x m, workspace
    return 8.0 * (2.0 * n_lmi * n_lmi * m + 2.0 * m * m + 20.0 * n_lmi * n_lmi + 4 * n_lin * m) + 5e7


def choose_solver(solver: str, n_lmi: int, n_vars: int, n_lin: int = 0) -> list:
    """Solvers to try, in order. ``"auto"``: CVXOPT (interior point suited to few variables
    and one large LMI), then Clarabel where its memory estimate is below 1.5 GB, then SCS.
    A named solver is tried alone."""
    if solver not in SOLVERS:
        raise ParameterError("solver", solver, f"must be one of {', '.join(SOLVERS)}")
    if solver != "auto":
        return [solver]
    out = ["CVXOPT"]
    if estimate_memory("CLARABEL", n_lmi, n_vars, n_lin) < _AUTO_CLARABEL_BYTES:
        out.append("CLARABEL")
    out.append("SCS")
    return out


def _check_installed(solver: str):
    import cvxpy as cp
    if solver not in cp.installed_solvers():
        raise ParameterError("solver", solver, f"not installed (installed: {', '.join(cp.installed_solvers())})")


def _solve(prob, solvers, what: str, n_lmi: int, n_vars: int, n_lin: int = 0,
           budget: float | None = None, solver_options: dict | None = None) -> dict:
    """Solve with the first solver of ``solvers`` that succeeds (memory check before each).

    A solver that fails (an error, a status other than optimal / optimal_inaccurate, a memory
    estimate over the budget) hands over to the next; the answer's ``solvers_failed`` lists
    their messages. InfeasibleError is raised at once (another solver would not make the LMI
    feasible). If every solver fails: a lone solver's own error, else a SolverError (a
    MemoryBudgetError if every one was over the budget) naming each solver and its status.
    """
    errors, kinds = [], []
    budget = memory_budget() if budget is None else float(budget)
    for solver in solvers:
        try:
            info = _solve_one(prob, solver, what, n_lmi, n_vars, n_lin, budget,
                              solver_options if len(solvers) == 1 else None)
            info["solvers_failed"] = errors
            return info
        except InfeasibleError:
            raise
        except (SolverError, MemoryBudgetError) as e:
            if len(solvers) == 1:
                raise
            errors.append(str(e))
            kinds.append(type(e))
    if not errors:
        raise SolverError(f"{what}: no solver to try")
    cls = MemoryBudgetError if all(k is MemoryBudgetError for k in kinds) else SolverError
    raise cls(f"{what}: every solver failed ({'; '.join(errors)})")


def _raw_status(raw) -> str | None:
    """The solver's own status word in cvxpy's raw result (Clarabel's ``status``, CVXOPT's
    ``"status"``, SCS's ``info["status"]``), or None."""
    st = getattr(raw, "status", None)
    if st is None and isinstance(raw, dict):
        st = raw.get("status")
        if st is None and isinstance(raw.get("info"), dict):
            st = raw["info"].get("status")
    return None if st is None else str(st)


def _cvxpy_solve(prob, solver: str, what: str, opts: dict) -> None:
    """``prob.solve(solver=solver, **opts)`` in its three public steps, so that a solver error
    names the solver's own status (cvxpy maps every failing one to 'solver_error')."""
    import cvxpy as cp
    data, chain, inverse = prob.get_problem_data(solver, solver_opts=opts)
    try:
        raw = chain.solve_via_data(prob, data, False, False, opts)
    except cp.error.SolverError as e:
        raise SolverError(f"{what}: {solver} failed: {e}") from None
    try:
        prob.unpack_results(raw, chain, inverse)
    except cp.error.SolverError:
        own = _raw_status(raw)
        note = "" if own == cp.SOLVER_ERROR else f" (cvxpy: {cp.SOLVER_ERROR!r})"
        raise SolverError(f"{what}: {solver} failed with status {own!r}{note}") from None


def _solve_one(prob, solver: str, what: str, n_lmi: int, n_vars: int, n_lin: int,
               budget: float, solver_options: dict | None) -> dict:
    import cvxpy as cp
    _check_installed(solver)
    est = estimate_memory(solver, n_lmi, n_vars, n_lin)
    if est > budget:
        raise MemoryBudgetError(
            f"{what}: {solver} on a {n_lmi} x {n_lmi} LMI with {n_vars} variables needs about "
            f"{est / 1e9:.1f} GB, budget {budget / 1e9:.1f} GB (choose another solver or a smaller N)")
    opts = dict(solver_options or {})
    if solver == "CVXOPT":
        opts.setdefault("kktsolver", "chol")
        opts.setdefault("max_iters", 200)
    if solver == "SCS":
        # bounded: SCS is the last fallback, and its point is re-certified exactly anyway
        opts.setdefault("max_iters", 20000)
        opts.setdefault("eps", 1e-7)
    t0 = time.perf_counter()
    _cvxpy_solve(prob, solver, what, opts)
    dt = time.perf_counter() - t0
    status = prob.status
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(f"{what}: {solver} reports the LMI infeasible ({status})")
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise SolverError(f"{what}: {solver} returned status {status!r}")
    # "optimal_inaccurate" is accepted only because every caller recomputes the LMI bound
    # of the returned point exactly (lmi_gamma) and rejects it if it is infinite.
    return {"solver": solver, "status": status, "solve_time_s": dt, "n_lmi": n_lmi,
            "n_vars": n_vars, "memory_estimate_bytes": est,
            "solver_iterations": getattr(prob.solver_stats, "num_iters", None)}


# --------------------------------------------------------------------------- numerics

def _sym(X):
    return 0.5 * (X + X.T)


def _check_shape(name, X, shape):
    """The boundary check of every LMI step's array inputs: the name and both shapes in the message."""
    if np.shape(X) != tuple(shape):
        raise ParameterError(name, np.shape(X), f"must have shape {tuple(shape)}")
    if not np.all(np.isfinite(X)):
        raise ParameterError(name, "non-finite entries", "must be finite")


def _check_trust(trust):
    if isinstance(trust, bool) or not isinstance(trust, (int, float, np.floating)) or not (0 < trust < np.inf):
        raise ParameterError("trust", trust, "must be a finite radius > 0")


def bmi_layout(P, A, B1, C, D11, G_w, G_z, bmat=np.block):
    """The one block layout of (10): ``[[PA + A'P, P B1, C'], [B1'P, G_w, D11'], [C, D11, G_z]]``.

    ``G_w``, ``G_z`` are the (nw, nw) and (nz, nz) diagonal blocks (``-gamma I`` in (10), zeros for
    the gamma-free part); ``bmat`` assembles the blocks (``np.block``, or ``cvxpy.bmat`` when P
    and gamma are variables).
    """
    PA = P @ A
    return bmat([[PA + PA.T, P @ B1, C.T],
                 [B1.T @ P, G_w, D11.T],
                 [C, D11, G_z]])


def bmi_matrix(plant, P, K, gamma) -> np.ndarray:
    """The matrix of (10) at (P, K, gamma), shape (n + nw + nz, n + nw + nz), symmetric."""
    Acl, B1, Ccl, D11 = plant.closed_loop(K)
    nw, nz = B1.shape[1], Ccl.shape[0]
    return bmi_layout(P, Acl, B1, Ccl, D11, -gamma * np.eye(nw), -gamma * np.eye(nz))


def gamma_min_affine(A0, B0, tol: float = 1e-12) -> float:
    """Smallest gamma with ``A0 - gamma B0 < 0`` (infimum; strict), ``B0 >= 0``.

    Splits off ker B0: on it A0 must be negative definite (else inf); the rest is a
    Schur complement and one symmetric eigenvalue problem.

    Parameters
    ----------
    A0, B0 : ndarray, shape (k, k), symmetric; B0 positive semidefinite.
    """
    A0 = _sym(np.asarray(A0, float))
    B0 = _sym(np.asarray(B0, float))
    lam, Q = np.linalg.eigh(B0)
    big = lam > tol * max(1.0, lam.max(initial=0.0))  # B0 = N'diag(0,I,I)N has eigenvalues in [0, 1]
    Qr, Qn, d = Q[:, big], Q[:, ~big], lam[big]
    Arr = Qr.T @ A0 @ Qr
    if Qn.shape[1]:
        Ann = _sym(Qn.T @ A0 @ Qn)
        try:
            c = np.linalg.cholesky(-Ann)
        except np.linalg.LinAlgError:
            return float("inf")
        Arn = Qr.T @ A0 @ Qn
        Y = scipy.linalg.solve_triangular(c, Arn.T, lower=True)
        Arr = Arr + Y.T @ Y          # A_rr - A_rn A_nn^-1 A_nr
    s = 1.0 / np.sqrt(d)
    return float(np.linalg.eigvalsh(_sym(s[:, None] * Arr * s[None, :])).max())


def _psi0_parts(plant, P, K):
    """Q = Acl'P + P Acl, S = [P B1, Ccl'], R0 = [[0, D11'], [D11, 0]]."""
    Acl, B1, Ccl, D11 = plant.closed_loop(K)
    PA = P @ Acl
    nw, nz = B1.shape[1], Ccl.shape[0]
    R0 = np.zeros((nw + nz, nw + nz))
    R0[:nw, nw:] = D11.T
    R0[nw:, :nw] = D11
    return PA + PA.T, np.hstack([P @ B1, Ccl.T]), R0


def lmi_gamma(plant, P, K) -> float:
    """Exact infimum of gamma for which (10) holds strictly with this (P, K); inf if none.

    ``M < 0`` iff ``Q = Acl'P + P Acl < 0`` and ``gamma > lambda_max(R0 + S' (-Q)^-1 S)``.
    """
    Q, S, R0 = _psi0_parts(plant, np.asarray(P, float), np.asarray(K, float))
    try:
        c = np.linalg.cholesky(-_sym(Q))
    except np.linalg.LinAlgError:
        return float("inf")
    Y = scipy.linalg.solve_triangular(c, S, lower=True)
    return float(np.linalg.eigvalsh(_sym(R0 + Y.T @ Y)).max())


def _sigma_max(D):
    return float(np.linalg.norm(D, 2)) if D.size else 0.0


# --------------------------------------------------------------------------- P-steps

def _eta_max(plant, K, gp, rel_tol=0.02, iters=40):
    """Largest eta with ``||[Ccl; sqrt(eta) I] (sI - Acl)^-1 B1 + [D11; 0]||_inf < gp`` (bisection).

    Each test is the bounded-real Hamiltonian at gp (``synthesis.hinf.hamiltonian`` of the system
    with the extra output sqrt(eta) x; stable Acl: the norm is < gp iff the Hamiltonian has no
    imaginary-axis eigenvalue), one eigenvalue problem of order 2n.
    """
    from synthesis.hinf import hamiltonian
    Acl, B1, Ccl, D11 = plant.closed_loop(K)
    n = Acl.shape[0]
    D_eta = np.vstack([D11, np.zeros((n, D11.shape[1]))])

    def ok(eta):
        H = hamiltonian(Acl, B1, np.vstack([Ccl, math.sqrt(eta) * np.eye(n)]), D_eta, gp)
        lam = np.linalg.eigvals(H)
        return bool(np.all(np.abs(lam.real) > 1e-9 * np.maximum(1.0, np.abs(lam))))
    if not ok(0.0):
        return 0.0
    lo, hi = 0.0, 1.0
    while ok(hi):
        lo, hi = hi, hi * 10.0
        if hi > 1e12:
            return lo
    for _ in range(iters):
        mid = 0.5 * (lo + hi) if lo > 0 else hi / 10.0
        if lo == 0 and mid < 1e-14:
            break
        if ok(mid):
            lo = mid
        else:
            hi = mid
        if lo > 0 and hi - lo < rel_tol * lo:
            break
    return lo


def _brl_riccati(Acl, B1, Ccl, D11, gp, eta):
    """P = X / gp, X the stabilising solution of the bounded-real ARE with Q = Ccl'Ccl + eta I."""
    n = Acl.shape[0]
    R = gp * gp * np.eye(B1.shape[1]) - D11.T @ D11
    Q = Ccl.T @ Ccl + eta * np.eye(n)
    S = Ccl.T @ D11
    # Diagonal state scaling x = T xb (balancing Acl): at large N the stiffness makes the
    # displacement and velocity blocks differ by ~omega_max.
    t = scipy.linalg.matrix_balance(Acl, permute=False, separate=True)[1][0]
    try:
        Xb = scipy.linalg.solve_continuous_are((Acl * t[None, :]) / t[:, None], B1 / t[:, None],
                                               t[:, None] * Q * t[None, :], -R, s=t[:, None] * S)
    except (np.linalg.LinAlgError, ValueError) as e:
        raise SolverError(f"P-step: bounded-real Riccati equation at gamma={gp:.6g} failed: {e}") from None
    X = _sym(Xb / t[:, None] / t[None, :])
    XB = X @ B1 + S
    res = Acl.T @ X + X @ Acl + Q + XB @ np.linalg.solve(R, XB.T)
    rel = float(np.abs(res).max() / max(1.0, np.abs(X).max() * np.abs(Acl).max()))
    P = X / gp
    if np.linalg.eigvalsh(P).min() <= 0:
        raise SolverError(f"P-step: Riccati solution at gamma={gp:.6g} is not positive definite")
    return P, rel


def pstep_bounded_real(plant, K, *, delta: float = 1e-4, interior: float = 0.5,
                       norm: float | None = None) -> tuple:
    """The P-step of (10) for fixed K in closed form (bounded-real lemma).

    The value of the P-step (the infimum of gamma over P) is ``||T_zw(K)||_inf``. P is
    built at ``gamma_p = (1 + delta) ||T||`` as ``X / gamma_p``, X the stabilising
    solution of the bounded-real Riccati equation with ``Q = Ccl'Ccl + eta I``::

        Acl'X + X Acl + Q + (X B1 + Ccl'D11)(gamma_p^2 I - D11'D11)^-1 (B1'X + D11'Ccl) = 0.

    With eta = 0 the Schur complement of (10) vanishes identically, and then no K-step can
    lower gamma (a perturbation sym(dK' G) of rank <= 2m cannot make a 2m x 2m zero matrix
    negative definite): Algorithms 1-2 would stall at their start. ``eta = interior *
    eta_max``, eta_max the largest margin for which the equation is solvable at gamma_p,
    puts P inside the feasible set with Schur complement ``-eta I``, as an interior-point
    solver's P would be.

    Parameters
    ----------
    plant : RegulatorPlant
    K : ndarray, shape (m, n)
    delta : float
        Relative gap of gamma_p above the optimum, > 0.
    interior : float
        Fraction of eta_max used, in [0, 1).
    norm : float, optional
        ``||T_zw(K)||_inf`` if already known.

    Returns
    -------
    P : ndarray, shape (n, n), positive definite
    gamma : float
        The P-step's optimal value, ``||T_zw(K)||_inf`` (an infimum, not attained).
    info : dict
        ``gamma_p``, ``eta``, ``gamma_lmi`` (:func:`lmi_gamma` of the returned P; <= gamma_p),
        ``riccati_residual``, ``time_s``.

    Raises
    ------
    InfeasibleError
        The loop is unstable: no P exists for any gamma.
    SolverError
        The Riccati equation has no stabilising solution or P is not positive definite.
    """
    from synthesis.hinf import closed_loop_norm
    t0 = time.perf_counter()
    if not delta > 0:
        raise ParameterError("riccati_delta", delta, "must be > 0")
    if not 0 <= interior < 1:
        raise ParameterError("riccati_interior", interior, "must be in [0, 1)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = closed_loop_norm(plant, K) if norm is None else float(norm)
    if not np.isfinite(g):
        raise InfeasibleError("P-step: the closed loop A + B2 K is not stable, (10) has no P > 0")
    Acl, B1, Ccl, D11 = plant.closed_loop(K)
    gp = (1.0 + delta) * max(g, _sigma_max(D11))
    eta0 = interior * _eta_max(plant, K, gp) if interior > 0 else 0.0
    # At large N the Riccati solution loses digits near eta_max; shrink eta until P certifies
    # gamma_p, and accept at eta = 0 a bound within 1e-3 of gamma_p (reported as it is).
    for eta in ([eta0, eta0 / 4, eta0 / 16, 0.0] if eta0 > 0 else [0.0]):
        P, rel = _brl_riccati(Acl, B1, Ccl, D11, gp, eta)
        gl = lmi_gamma(plant, P, K)
        if gl <= gp * (1 + 1e-6):
            break
    if not gl <= gp * (1 + 1e-3):
        raise SolverError(f"P-step: Riccati P does not satisfy (10) at gamma={gp:.6g} (LMI bound {gl:.6g})")
    return P, g, {"gamma_p": gp, "eta": eta, "gamma_lmi": gl, "riccati_residual": rel,
                  "time_s": time.perf_counter() - t0, "method": "riccati"}


def pstep_sdp(plant, K, *, solver: str = "auto", margin: float = DEFAULT_MARGIN,
              P_ref=None, trust: float | None = None, budget: float | None = None,
              solver_options: dict | None = None) -> tuple:
    """The P-step as the literal SDP: minimise gamma over P > 0 subject to (10), K fixed.

    With ``P_ref`` and ``trust`` it is problem (13) of Algorithm 3:
    ``|P - P_ref|_ij <= trust`` for every entry (entrywise L-infinity norm).

    Returns
    -------
    P : ndarray, shape (n, n)
    gamma : float
        The solver's optimal gamma.
    info : dict
        Solver diagnostics plus ``gamma_lmi`` (:func:`lmi_gamma` of the returned P).
    """
    import cvxpy as cp
    # Constants
    Acl, B1, Ccl, D11 = plant.closed_loop(K)
    n, nw, nz = Acl.shape[0], B1.shape[1], Ccl.shape[0]
    if trust is not None:
        _check_trust(trust)
        if P_ref is None:
            raise ParameterError("trust", trust, f"a trust region needs P_ref (the center), shape ({n}, {n})")
        _check_shape("P_ref", np.asarray(P_ref, float), (n, n))
    ntot = n + nw + nz
    n_vars = n * (n + 1) // 2 + 1
    n_lin = 0 if trust is None else 2 * n * n
    solver = choose_solver(solver, ntot, n_vars, n_lin)
    # Variables
    P = cp.Variable((n, n), symmetric=True)
    gamma = cp.Variable()
    # Objective
    objective = cp.Minimize(gamma)
    # Constraints (blocks written symmetric)
    M = bmi_layout(P, Acl, B1, Ccl, D11, -gamma * np.eye(nw), -gamma * np.eye(nz), bmat=cp.bmat)
    constraints = [M << -margin * np.eye(ntot), P >> margin * np.eye(n)]
    if trust is not None:
        constraints.append(cp.abs(P - np.asarray(P_ref, float)) <= trust)
    prob = cp.Problem(objective, constraints)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        info = _solve(prob, solver, "P-step SDP", ntot, n_vars, n_lin, budget, solver_options)
    Pv = _sym(np.asarray(P.value))
    info["gamma_lmi"] = lmi_gamma(plant, Pv, K)
    if not np.isfinite(info["gamma_lmi"]):
        raise SolverError(f"P-step SDP: {solver} returned ({info['status']}) a P for which (10) fails")
    info["method"] = "sdp"
    return Pv, float(gamma.value), info


# --------------------------------------------------------------------------- K-step

def row_masks(mask_rows, n: int):
    """The pattern of K in which only the rows in ``mask_rows`` (0-based) are constrained to S.

    Returns
    -------
    ndarray of bool, shape (n, 2n)
        True where K may be non-zero.
    """
    from synthesis.structure import structure_mask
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


def _kstep_lowrank(A0, B0, Ub, Vb, rows, cols, margin, G_lin=None, h_lin=None, max_iters=200):
    """The K-step SDP by CVXOPT's cone solver with a Schur complement built from low rank.

    Solves ``min gamma`` s.t. ``A0 - gamma B0 + sum_i theta_i G_i <= -margin I`` (and
    ``G_lin [theta; gamma] <= h_lin``), where ``G_i = u_i v_i' + v_i u_i'`` with
    ``u_i = Ub[:, rows_i]``, ``v_i = Vb[:, cols_i]``: each free gain entry moves the LMI by a
    rank-2 matrix. A generic solver forms ``tr(W G_i W G_j)`` from dense ``G_i`` (the cost that
    dominates the cvxpy path, ~n_theta n_lmi^3 per iteration); here, with the scaling's
    ``S = rti rti'``, ``tr(G_i S G_j S) = 2 ((v_i'S u_j)(v_j'S u_i) + (v_i'S v_j)(u_i'S u_j))``
    comes from three small products, ``O(n_lmi^3 + n_theta^2)`` per iteration.

    Returns
    -------
    theta : ndarray, shape (n_theta,)
    gamma : float
    info : dict
    """
    import cvxopt
    from cvxopt import misc, solvers

    # Constants
    n_lmi = A0.shape[0]
    n_theta = rows.size
    n_x = n_theta + 1
    n_lin = 0 if G_lin is None else G_lin.shape[0]
    Gl = np.zeros((n_lin, n_x)) if G_lin is None else np.asarray(G_lin, float)
    hl = np.zeros(n_lin) if h_lin is None else np.asarray(h_lin, float)
    Gg = -_sym(B0)                                    # the LMI's gamma direction
    h_s = -(_sym(A0) + margin * np.eye(n_lmi))           # s = h - G x >= 0  <=>  LMI <= -margin I
    dims = {"l": n_lin, "q": [], "s": [n_lmi]}
    h = cvxopt.matrix(np.concatenate([hl, h_s.ravel(order="F")]))
    c = cvxopt.matrix(np.concatenate([np.zeros(n_theta), [1.0]]))    # Objective: min gamma

    def lmi_of(x):
        Kt = np.zeros((Ub.shape[1], Vb.shape[1]))
        Kt[rows, cols] = x[:n_theta]
        Z = Ub @ Kt @ Vb.T
        return Z + Z.T + x[n_theta] * Gg

    def lmi_adjoint(Z):
        Zs = np.tril(Z) + np.tril(Z, -1).T            # CVXOPT reads the lower triangle
        T = Ub.T @ Zs @ Vb
        return np.concatenate([2.0 * T[rows, cols], [np.sum(Gg * Zs)]])

    def G(x, y, alpha=1.0, beta=0.0, trans="N"):
        if trans == "N":
            xv = np.asarray(x).ravel()
            out = np.concatenate([Gl @ xv, lmi_of(xv).ravel(order="F")])
        else:
            zv = np.asarray(x).ravel()
            out = Gl.T @ zv[:n_lin] + lmi_adjoint(zv[n_lin:].reshape(n_lmi, n_lmi, order="F"))
        yv = np.asarray(y).ravel()
        y[:] = cvxopt.matrix(alpha * out + beta * yv)

    def kktsolver(W):
        rti = np.asarray(W["rti"][0])
        S = rti @ rti.T
        SU, SV = S @ Ub, S @ Vb
        SUU, SVV, SVU = Ub.T @ SU, Vb.T @ SV, Vb.T @ SU
        H = np.empty((n_x, n_x))
        H[:n_theta, :n_theta] = 2.0 * (SVU[np.ix_(cols, rows)] * SVU[np.ix_(cols, rows)].T
                           + SVV[np.ix_(cols, cols)] * SUU[np.ix_(rows, rows)])
        Q = S @ Gg @ S
        hg = 2.0 * (Ub.T @ Q @ Vb)[rows, cols]
        H[:n_theta, n_theta] = hg
        H[n_theta, :n_theta] = hg
        H[n_theta, n_theta] = np.sum(Gg * Q)
        if n_lin:
            di = np.asarray(W["di"]).ravel()
            H += Gl.T @ ((di ** 2)[:, None] * Gl)
        try:
            cf = scipy.linalg.cho_factor(_sym(H))
            solve = lambda b: scipy.linalg.cho_solve(cf, b)  # noqa: E731
        except np.linalg.LinAlgError:
            lu = scipy.linalg.lu_factor(H)
            solve = lambda b: scipy.linalg.lu_solve(lu, b)  # noqa: E731

        def f(x, y, z):
            # ux = H^-1 (bx + G' W^-1 W^-T bz);  z := W uz = W^-T (G ux - bz)
            t = cvxopt.matrix(z)
            misc.scale(t, W, trans="T", inverse="I")
            misc.scale(t, W, inverse="I")
            gt = cvxopt.matrix(0.0, (n_x, 1))
            G(t, gt, trans="T")
            ux = solve(np.asarray(x).ravel() + np.asarray(gt).ravel())
            x[:] = cvxopt.matrix(ux)
            gz = cvxopt.matrix(0.0, (n_lin + n_lmi * n_lmi, 1))
            G(cvxopt.matrix(ux), gz)
            r = gz - z
            misc.scale(r, W, trans="T", inverse="I")
            z[:] = r
        return f

    # Constraints: G x + s = h, s in the cones; solved, status checked
    t0 = time.perf_counter()
    opts = {"show_progress": False, "maxiters": int(max_iters)}
    try:
        sol = solvers.conelp(c, G, h, dims, kktsolver=kktsolver, options=opts)
    except (ValueError, ArithmeticError) as e:
        raise SolverError(f"K-step SDP: lowrank failed: {e}") from None
    status = sol["status"]
    if status == "primal infeasible":
        raise InfeasibleError("K-step SDP: lowrank reports the LMI infeasible (primal infeasible)")
    if sol["x"] is None or status not in ("optimal", "unknown"):
        raise SolverError(f"K-step SDP: lowrank returned status {status!r}")
    x = np.asarray(sol["x"]).ravel()
    # "unknown" (stalled near the optimum) is accepted for the same reason as in _solve_one:
    # the caller recomputes the LMI bound of the returned K exactly and rejects an infinite one.
    info = {"solver": "lowrank", "status": "optimal" if status == "optimal" else "optimal_inaccurate",
            "solve_time_s": time.perf_counter() - t0, "solver_iterations": sol.get("iterations"),
            "gap": sol.get("gap"), "relative_gap": sol.get("relative gap"), "memory_estimate_bytes": None}
    return x[:n_theta], float(x[n_theta]), info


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
    _check_shape("P", P, (n, n))
    mask = np.asarray(mask, dtype=bool)
    _check_shape("mask", mask, (m, n))
    if trust is not None:
        _check_trust(trust)
        if K_ref is None:
            raise ParameterError("trust", trust, "a trust region needs K_ref (the center), shape "
                                                 f"({m}, {n})")
        K_ref = np.asarray(K_ref, float)
        _check_shape("K_ref", K_ref, (m, n))
        if mask.all(axis=1).any():
            raise ParameterError("trust", trust, "a trust region needs every row of K constrained")
    return _sym(P), mask, K_ref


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
    A0 = _sym(N.T @ Psi0 @ N)
    B0 = _sym(N.T @ (minus_J[:, None] * N))
    entry_rows, entry_cols = np.nonzero(mask[constrained_rows])
    A0s = B0s = Ub = Vb = None
    if constrained_rows.size:
        A0s, B0s, Ub, Vb = _equilibrated(A0, B0, N, U[constrained_rows], n)
    trust_center = None if trust is None else K_ref[constrained_rows][entry_rows, entry_cols]
    return _KStepLMI(n_states=n, n_inputs=m, free_rows=free_rows, constrained_rows=constrained_rows,
                     entry_rows=entry_rows, entry_cols=entry_cols, A0=A0, B0=B0, A0s=A0s, B0s=B0s, Ub=Ub,
                     Vb=Vb, gamma_floor=_sigma_max(D11) if free_rows.size else None,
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
    """The constrained rows by :func:`_kstep_lowrank` (linear constraints as rows of G_lin)."""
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
    theta, gamma, info = _kstep_lowrank(problem.A0s, problem.B0s, problem.Ub, problem.Vb, problem.entry_rows,
                                        problem.entry_cols, opts.margin, G_lin, h_lin)
    info["n_vars"] = n_theta + 1
    return theta, gamma, gamma, info


def _kstep_cvxpy_path(problem, opts: _KStepOptions):
    """The constrained rows as a cvxpy SDP, solved by :func:`_solve` (solver chain of :func:`choose_solver`)."""
    import cvxpy as cp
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
        info = _solve(prob, solvers, "K-step SDP", n_lmi, n_theta + 1, problem.n_lin, opts.budget,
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
    :func:`_kstep_lowrank` alone; ``"auto"`` tries it first and, if it fails or its K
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


# --------------------------------------------------------------------------- LMI (11)

def controllability_p0(plant, *, method: str = "energy", eps: float = 0.25, t_factor: float = 2.0,
                       solver: str = "auto", margin: float = 1e-6, budget: float | None = None) -> tuple:
    """A solution P0 > 0 of the controllability LMI (11) ``A'P + PA - B2 B2' < 0``.

    (11) does not fix the scale of P: with P a solution so is ``tP`` for 0 < t <= 1, and
    ``P + sE`` for s >= 0, E the beam's energy matrix (``A'E + EA <= 0``). The choice:

    ``method="energy"`` (default): ``P0 = t E + eps X``, ``E = diag(M S, M)``,
    ``X = [[0, M], [M, 0]]`` (M the mass weights, S the stiffness ``-A21``). For the
    undamped beam ``A'P0 + P0 A - B B' = diag(-2 eps M S, (2 eps M - I))``, negative for
    0 < eps < 1/2; eps = 1/4 centres it. P0 > 0 needs ``t > eps rho`` with
    ``rho = max(-eig(X, E))`` (= 1/omega_1 for the paper's beam); ``t = t_factor eps rho``
    with t_factor = 2 keeps P0 between 1x and 3x the energy metric ``eps rho E``. The
    cross term eps X is what makes (10) feasible with P0: ker(B'P0) is then dissipative.

    ``method="sdp"``: the literal LMI (11) with margin, normalised by ``trace P = n``.

    Returns
    -------
    P0 : ndarray, shape (n, n)
    info : dict
        ``lmi11_max_eig`` (max eigenvalue of A'P0 + P0 A - B B', < 0), ``p0_min_eig``.
    """
    from sim.beam import mass_weights
    A, B = plant.A, plant.B2
    n = A.shape[0]
    if method == "energy":
        if not 0 < eps < 0.5:
            raise ParameterError("p0_eps", eps, "must be in (0, 1/2)")
        if not t_factor > 1:
            raise ParameterError("p0_t_factor", t_factor, "must be > 1")
        nn = n // 2
        Mw = np.diag(mass_weights(nn, plant.spec.bc))
        S = -A[nn:, :nn]
        E = np.block([[_sym(Mw @ S), np.zeros((nn, nn))], [np.zeros((nn, nn)), Mw]])
        X = np.block([[np.zeros((nn, nn)), Mw], [Mw, np.zeros((nn, nn))]])
        rho = float(np.max(-scipy.linalg.eigvalsh(X, E)))
        t = t_factor * eps * rho
        P0 = t * E + eps * X
        info = {"method": "energy", "eps": eps, "t": t, "rho": rho}
    elif method == "sdp":
        import cvxpy as cp
        # Constants
        BB = B @ B.T
        solver_r = choose_solver(solver, n, n * (n + 1) // 2)
        # Variables
        P = cp.Variable((n, n), symmetric=True)
        # Objective: feasibility with the trace normalisation
        objective = cp.Minimize(0)
        # Constraints
        PA = P @ A
        constraints = [PA + PA.T - BB << -margin * np.eye(n), P >> margin * np.eye(n), cp.trace(P) == n]
        prob = cp.Problem(objective, constraints)
        info = _solve(prob, solver_r, "LMI (11)", n, n * (n + 1) // 2, 0, budget)
        P0 = _sym(np.asarray(P.value))
        info["method"] = "sdp"
    else:
        raise ParameterError("p0", method, "must be 'energy' or 'sdp'")
    PA = P0 @ A
    info["lmi11_max_eig"] = float(np.linalg.eigvalsh(_sym(PA + PA.T - B @ B.T)).max())
    info["p0_min_eig"] = float(np.linalg.eigvalsh(P0).min())
    if not (info["lmi11_max_eig"] < 0 and info["p0_min_eig"] > 0):
        raise SolverError(f"LMI (11): P0 ({method}) does not satisfy it: max eig "
                          f"{info['lmi11_max_eig']:.3g}, min eig(P0) {info['p0_min_eig']:.3g}")
    return P0, info
