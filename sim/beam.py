"""The semi-discrete Euler-Bernoulli beam: stencil matrices and state space (eq. 3-7).

Two boundary-condition variants, see also ``docs/MODEL.md`` ("The models' contracts as built"):

``bc="paper"`` -- eq. (5) exactly as printed. Its ghost points are
    ``w_-1 = -w_1`` (odd reflection: zero *moment*, a pinned root, not zero slope)
    and ``w_N+1 = w_N``, ``w_N+2 = w_N-1`` (even reflection about x = L + h/2: zero
    slope and zero shear there, a *sliding* tip). The matrix is symmetric and is a
    second-order approximation of a pinned-sliding beam of length L + h/2, not of
    the cantilever (2) the paper intends.

``bc="clamped"`` -- a correct second-order clamped-free stencil:
    root ``w_0 = 0``, ``w_-1 = w_1`` (zero slope, central difference);
    tip ``w_N+1 = 2 w_N - w_N-1`` (zero moment, w''(L) = 0) and
    ``w_N+2 = w_N-2 - 4 w_N-1 + 4 w_N`` (zero shear, w'''(L) = 0 by the central
    third difference). Rows: first ``7 -4 1``, last two ``1 -4 5 -2`` and
    ``2 -4 2``. The matrix is not symmetric, but ``M A_h`` is, with the lumped
    mass weighting ``M = diag(1, ..., 1, 1/2)`` (trapezoidal rule: the tip node
    carries half a segment). ``M A_h`` is positive definite, so the model is
    conservative in the energy ``1/2 v' M v + 1/2 (b^2/h^4) w' M A_h w``.

The input u enters as ``B = [0; I]``: it is an *acceleration* (m/s^2, force per
unit mass), whatever the paper calls it.
"""

from __future__ import annotations

import numpy as np

from sim.params import ModelSpec

__all__ = ["stencil", "mass_weights", "curvature_factor", "stiffness", "state_space", "energy",
           "node_positions", "natural_frequencies"]


def stencil(n: int, bc: str = "paper") -> np.ndarray:
    """The N x N fourth-difference matrix A_h of eq. (5) (dimensionless).

    Parameters
    ----------
    n : int
        Number of segments N >= 4.
    bc : {"paper", "clamped"}

    Returns
    -------
    ndarray, shape (n, n)
    """
    ModelSpec(n=n, bc=bc)  # the one validator of n and bc
    A = np.zeros((n, n))
    for j in range(n):
        for off, c in ((-2, 1.0), (-1, -4.0), (0, 6.0), (1, -4.0), (2, 1.0)):
            if 0 <= j + off < n:
                A[j, j + off] = c
    if bc == "paper":
        A[0, 0] = 5.0                      # w_-1 = -w_1
        A[n - 2, n - 1] = -3.0             # w_N+1 = w_N
        A[n - 1, n - 2:] = [-3.0, 2.0]     # w_N+1 = w_N, w_N+2 = w_N-1
    else:
        A[0, 0] = 7.0                      # w_-1 = w_1
        A[n - 2, n - 3:] = [-4.0, 5.0, -2.0]        # w_N+1 = 2w_N - w_N-1
        A[n - 1, n - 3:] = [2.0, -4.0, 2.0]         # and w_N+2 = w_N-2 - 4w_N-1 + 4w_N
    return A


def mass_weights(n: int, bc: str = "paper") -> np.ndarray:
    """Diagonal of the lumped mass weighting M that makes ``M A_h`` symmetric, shape (n,).

    All ones for ``paper`` (already symmetric); the tip node weighs 1/2 for ``clamped``.
    """
    m = np.ones(n)
    if bc == "clamped":
        m[-1] = 0.5
    return m


def curvature_factor(n: int, bc: str = "paper"):
    """Factor ``M A_h = G' diag(c) G`` into second differences: the discrete strain energy.

    Row j of G (j = 0..N) is the second difference ``w_j+1 - 2 w_j + w_j-1`` at node j
    with the ghost points of ``bc`` substituted, so ``1/2 (b^2/h^4) w' M A_h w =
    1/2 (b^2/h^4) sum_j c_j kappa_j^2`` is a quadrature of ``1/2 int b^2 w_xx^2``.
    ``clamped``: trapezoidal weights (``c_0 = c_N = 1/2``; ``kappa_0 = 2 w_1``,
    ``kappa_N = 0``). ``paper``: ``kappa_0 = 0`` (pinned), ``c_N = 1`` (the
    sliding tip mirrors the last cell about x = L + h/2).

    Returns
    -------
    G : ndarray, shape (n + 1, n)
    c : ndarray, shape (n + 1,)
    """
    ModelSpec(n=n, bc=bc)
    G = np.zeros((n + 1, n))
    for j in range(1, n):                  # interior nodes 1..N-1: w_0 = 0 handled by omission
        G[j, j - 1] = -2.0
        if j >= 2:
            G[j, j - 2] = 1.0
        G[j, j] = 1.0
    c = np.ones(n + 1)
    c[0] = 0.5
    if bc == "paper":
        G[n, n - 2:] = [1.0, -1.0]         # w_N+1 = w_N
    else:
        G[0, 0] = 2.0                      # w_-1 = w_1, w_0 = 0
        c[n] = 0.5                         # kappa_N = 0 (w_N+1 = 2w_N - w_N-1)
    return G, c


def stiffness(spec: ModelSpec) -> np.ndarray:
    """``(b^2/h^4) A_h``, 1/s^2, shape (N, N): ``w_tt = -stiffness @ w`` undamped."""
    return spec.params.b2 / spec.h ** 4 * stencil(spec.n, spec.bc)


def _damping_matrix(spec: ModelSpec, Kst: np.ndarray) -> np.ndarray:
    if spec.damping == 0.0:
        return np.zeros_like(Kst)
    if spec.damping_model == "kelvin_voigt":
        return spec.damping * Kst
    # modal: 2 zeta Omega, Omega the M-weighted matrix square root of Kst
    m = mass_weights(spec.n, spec.bc)
    s = np.sqrt(m)
    S = (s[:, None] * Kst) / s[None, :]
    S = 0.5 * (S + S.T)
    lam, V = np.linalg.eigh(S)
    Om = (V * np.sqrt(np.clip(lam, 0.0, None))) @ V.T
    return 2.0 * spec.damping * (Om / s[:, None]) * s[None, :]


def state_space(spec: ModelSpec):
    """State-space matrices of eq. (6)-(7), state x = [w; w_dot] (m, m/s).

    Returns
    -------
    A : ndarray, shape (2N, 2N)
        ``[[0, I], [-(b^2/h^4) A_h, -C_d]]``, C_d the damping matrix (1/s).
    B : ndarray, shape (2N, N)
        ``[0; I]``; u is an acceleration, m/s^2.
    C : ndarray, shape (2N, 2N)
        Identity.
    D : ndarray, shape (2N, N)
        ``[0; I]`` as printed in eq. (7).
    """
    n = spec.n
    Kst = stiffness(spec)
    I = np.eye(n)  # noqa: E741
    Z = np.zeros((n, n))
    A = np.block([[Z, I], [-Kst, -_damping_matrix(spec, Kst)]])
    B = np.vstack([Z, I])
    C = np.eye(2 * n)
    D = np.vstack([Z, I])
    return A, B, C, D


def energy(spec: ModelSpec, x: np.ndarray) -> np.ndarray:
    """Mass-weighted mechanical energy per unit (rho A_c h), m^2/s^2.

    ``E = 1/2 v' M v + 1/2 w' M Kst w``, conserved by the undamped model.

    Parameters
    ----------
    x : ndarray, shape (2N,) or (T, 2N)

    Returns
    -------
    ndarray, shape () or (T,)
    """
    x = np.asarray(x, dtype=float)
    n = spec.n
    m = mass_weights(n, spec.bc)
    MK = m[:, None] * stiffness(spec)
    w, v = x[..., :n], x[..., n:]
    return 0.5 * np.einsum("...i,i,...i->...", v, m, v) + 0.5 * np.einsum("...i,ij,...j->...", w, MK, w)


def node_positions(spec: ModelSpec) -> np.ndarray:
    """x_j = j h, j = 1..N, m, shape (N,)."""
    return spec.h * np.arange(1, spec.n + 1)


def natural_frequencies(spec: ModelSpec) -> np.ndarray:
    """Undamped natural frequencies omega_k of the discrete model, rad/s, ascending, shape (N,).

    Computed as ``(b/h^2)`` times the singular values of ``diag(c)^1/2 G M^-1/2``
    (:func:`curvature_factor`) rather than as square roots of eigenvalues of the
    stiffness: the relative error of the lowest frequency is then ``eps sqrt(cond)``
    instead of ``eps cond`` (cond ~ N^4 ~ 1e9 at N = 160).
    """
    G, c = curvature_factor(spec.n, spec.bc)
    m = mass_weights(spec.n, spec.bc)
    F = np.sqrt(c)[:, None] * G / np.sqrt(m)[None, :]
    sv = np.linalg.svd(F, compute_uv=False)
    return np.sort(spec.params.b / spec.h ** 2 * sv)
