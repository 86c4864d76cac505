"""The paper's BMI (10): its matrix, its exact bound for a given (P, K), and the checks of its steps.

The BMI (10) of the regulator plant, for u = K x, is ``M(P, K, gamma) < 0`` with::

    M = [[Acl' P + P Acl,  P B1,     Ccl'   ],
         [B1' P,           -gamma I, D11'   ],
         [Ccl,             D11,      -gamma I]],   Acl = A + B2 K,  Ccl = C1 + D12 K.

It is affine in (K, gamma) for fixed P and in (P, gamma) for fixed K, so::

    M = Psi0(P) + gamma J + sym(U(P)' K V),
    J = -diag(0_n, I_nw, I_nz),   U = [B2' P, 0, D12'],   V = [I_n, 0, 0].

The steps that solve it: the P-steps (:mod:`synthesis.pstep`), the K-step
(:mod:`synthesis.kstep`, its structured solver :mod:`synthesis.lowrank`), the controllability
LMI (11) (:mod:`synthesis.controllability`); their SDPs are solved through :mod:`synthesis.sdp`.

:func:`lmi_gamma` is the exact smallest gamma for which (10) holds with given (P, K): a Schur
complement and one symmetric eigenvalue problem, no solver. This is "the LMI bound of an iterate"
every history entry reports.

Strict inequalities are imposed with an explicit margin ``M <= -margin * I`` (an identity
matrix: a scalar on the right of ``<<`` would broadcast to every entry in cvxpy).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from common.errors import ParameterError

__all__ = ["DEFAULT_MARGIN", "bmi_layout", "bmi_matrix", "gamma_min_affine", "lmi_gamma", "sym", "sigma_max",
           "check_shape", "check_trust"]

#: Margin of the strict LMIs, M <= -margin I.
DEFAULT_MARGIN = 1e-7


def sym(X):
    """The symmetric part of a square matrix, ``(X + X') / 2``."""
    return 0.5 * (X + X.T)


def check_shape(name, X, shape):
    """The boundary check of every LMI step's array inputs: the name and both shapes in the message."""
    if np.shape(X) != tuple(shape):
        raise ParameterError(name, np.shape(X), f"must have shape {tuple(shape)}")
    if not np.all(np.isfinite(X)):
        raise ParameterError(name, "non-finite entries", "must be finite")


def check_trust(trust):
    """A trust radius of problems (12)-(13): a finite number > 0."""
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
    A0 = sym(np.asarray(A0, float))
    B0 = sym(np.asarray(B0, float))
    lam, Q = np.linalg.eigh(B0)
    big = lam > tol * max(1.0, lam.max(initial=0.0))  # B0 = N'diag(0,I,I)N has eigenvalues in [0, 1]
    Qr, Qn, d = Q[:, big], Q[:, ~big], lam[big]
    Arr = Qr.T @ A0 @ Qr
    if Qn.shape[1]:
        Ann = sym(Qn.T @ A0 @ Qn)
        try:
            c = np.linalg.cholesky(-Ann)
        except np.linalg.LinAlgError:
            return float("inf")
        Arn = Qr.T @ A0 @ Qn
        Y = scipy.linalg.solve_triangular(c, Arn.T, lower=True)
        Arr = Arr + Y.T @ Y          # A_rr - A_rn A_nn^-1 A_nr
    s = 1.0 / np.sqrt(d)
    return float(np.linalg.eigvalsh(sym(s[:, None] * Arr * s[None, :])).max())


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
        c = np.linalg.cholesky(-sym(Q))
    except np.linalg.LinAlgError:
        return float("inf")
    Y = scipy.linalg.solve_triangular(c, S, lower=True)
    return float(np.linalg.eigvalsh(sym(R0 + Y.T @ Y)).max())


def sigma_max(D):
    """Largest singular value of D (0 for an empty matrix)."""
    return float(np.linalg.norm(D, 2)) if D.size else 0.0

