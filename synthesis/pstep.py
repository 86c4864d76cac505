"""The P-step of the BMI (10): fix K, minimise gamma over P.

* :func:`pstep_bounded_real` -- in closed form. By the bounded-real lemma its infimum is
  ``||T_zw(K)||_inf``; P comes from the H-infinity Riccati equation at
  ``gamma = (1 + delta) ||T||`` (``X = gamma P`` is the stabilising solution of the unscaled
  bounded-real ARE).
* :func:`pstep_sdp` -- the same P-step as the literal SDP (and, with a trust region, problem
  (13) of Algorithm 3), in the Constants / Variables / Objective / Constraints layout of dkpy's
  ``HinfSynLmi``, solved by :func:`synthesis.sdp.solve_sdp`.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import scipy.linalg

from common.errors import InfeasibleError, ParameterError, SolverError
from synthesis.bmi import DEFAULT_MARGIN, bmi_layout, check_shape, check_trust, lmi_gamma, sigma_max, sym
from synthesis.hinf import closed_loop_norm, hamiltonian
from synthesis.sdp import choose_solver, solve_sdp

__all__ = ["pstep_bounded_real", "pstep_sdp"]


def _eta_max(plant, K, gp, rel_tol=0.02, iters=40):
    """Largest eta with ``||[Ccl; sqrt(eta) I] (sI - Acl)^-1 B1 + [D11; 0]||_inf < gp`` (bisection).

    Each test is the bounded-real Hamiltonian at gp (``synthesis.hinf.hamiltonian`` of the system
    with the extra output sqrt(eta) x; stable Acl: the norm is < gp iff the Hamiltonian has no
    imaginary-axis eigenvalue), one eigenvalue problem of order 2n.
    """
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
    X = sym(Xb / t[:, None] / t[None, :])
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
    gp = (1.0 + delta) * max(g, sigma_max(D11))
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
    import cvxpy as cp      # heavy (about 1 s): only the SDP path needs it
    # Constants
    Acl, B1, Ccl, D11 = plant.closed_loop(K)
    n, nw, nz = Acl.shape[0], B1.shape[1], Ccl.shape[0]
    if trust is not None:
        check_trust(trust)
        if P_ref is None:
            raise ParameterError("trust", trust, f"a trust region needs P_ref (the center), shape ({n}, {n})")
        check_shape("P_ref", np.asarray(P_ref, float), (n, n))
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
        info = solve_sdp(prob, solver, "P-step SDP", ntot, n_vars, n_lin, budget, solver_options)
    Pv = sym(np.asarray(P.value))
    info["gamma_lmi"] = lmi_gamma(plant, Pv, K)
    if not np.isfinite(info["gamma_lmi"]):
        raise SolverError(f"P-step SDP: {solver} returned ({info['status']}) a P for which (10) fails")
    info["method"] = "sdp"
    return Pv, float(gamma.value), info

