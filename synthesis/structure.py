"""The admissible set S of eq. (9): K = [K1 K2], both tridiagonal.

One validator (:func:`check_gain`) for every place that accepts a K, and the
parametrisation of S by its 6N - 4 free entries (row-major over K1's band, then
K2's band) that the solvers optimise over. numpy only.
"""

from __future__ import annotations

import numpy as np

from sim.errors import StructureError

__all__ = ["band_mask", "structure_mask", "free_index", "n_free", "pack", "unpack",
           "check_gain", "project", "row_band", "from_row_bands", "diagonal_mask", "full_mask"]


def band_mask(n: int) -> np.ndarray:
    """Boolean N x N tridiagonal pattern T of eq. (9)."""
    i = np.arange(n)
    return np.abs(i[:, None] - i[None, :]) <= 1


def structure_mask(n: int) -> np.ndarray:
    """Boolean N x 2N pattern of S: ``[T T]``."""
    b = band_mask(n)
    return np.hstack([b, b])


def diagonal_mask(n: int) -> np.ndarray:
    """N x 2N pattern ``[I I]``: no communication between segments."""
    e = np.eye(n, dtype=bool)
    return np.hstack([e, e])


def full_mask(n: int) -> np.ndarray:
    """N x 2N all-true pattern: centralised feedback."""
    return np.ones((n, 2 * n), dtype=bool)


def free_index(n: int, mask: np.ndarray | None = None):
    """Row and column indices of the free entries, in the canonical order.

    Returns
    -------
    rows, cols : ndarray of int, shape (p,)
        p = 6N - 4 for the default mask S.
    """
    mask = structure_mask(n) if mask is None else np.asarray(mask, dtype=bool)
    return np.nonzero(mask)


def n_free(n: int) -> int:
    """Number of free entries of K in S: 2 (3N - 2) = 6N - 4."""
    return 6 * n - 4


def pack(K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Free entries of K (which must lie in the pattern), shape (p,)."""
    K = np.asarray(K, dtype=float)
    n = K.shape[0]
    mask = structure_mask(n) if mask is None else mask
    check_gain(K, n, mask=mask)
    return K[np.asarray(mask, dtype=bool)]


def unpack(theta: np.ndarray, n: int, mask: np.ndarray | None = None) -> np.ndarray:
    """K of shape (N, 2N) from its free entries theta, shape (p,)."""
    mask = structure_mask(n) if mask is None else np.asarray(mask, dtype=bool)
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (int(mask.sum()),):
        raise StructureError(f"theta has shape {theta.shape}, expected ({int(mask.sum())},) free entries")
    K = np.zeros((n, 2 * n))
    K[mask] = theta
    return K


def project(K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """K with every entry outside the pattern set to zero."""
    K = np.array(K, dtype=float)
    mask = structure_mask(K.shape[0]) if mask is None else np.asarray(mask, dtype=bool)
    K[~mask] = 0.0
    return K


def check_gain(K, n: int | None = None, *, mask: np.ndarray | None = None, tol: float = 0.0,
               name: str = "K") -> np.ndarray:
    """The one validator of a gain matrix: shape (N, 2N), finite, zero outside the pattern.

    Parameters
    ----------
    K : array_like, shape (N, 2N)
    n : int, optional
        Expected N.
    mask : ndarray of bool, shape (N, 2N), optional
        Admissible pattern; default S (tridiagonal K1, K2).
    tol : float
        Largest magnitude tolerated outside the pattern.

    Returns
    -------
    ndarray
        K as a float array.

    Raises
    ------
    StructureError
        Naming the first offending entry (1-based row, column).
    """
    K = np.asarray(K, dtype=float)
    if K.ndim != 2 or K.shape[1] != 2 * K.shape[0]:
        raise StructureError(f"{name} has shape {K.shape}, expected (N, 2N)")
    if n is not None and K.shape[0] != n:
        raise StructureError(f"{name} has N={K.shape[0]} rows, expected N={n}")
    bad = ~np.isfinite(K)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise StructureError(f"{name}[{i + 1},{j + 1}]={K[i, j]!r} is not finite")
    mask = structure_mask(K.shape[0]) if mask is None else np.asarray(mask, dtype=bool)
    out = (~mask) & (np.abs(K) > tol)
    if out.any():
        i, j = np.argwhere(out)[0]
        raise StructureError(f"{name}[{i + 1},{j + 1}]={K[i, j]!r} is outside the tridiagonal band "
                             f"(row {i + 1} may use columns {max(1, i)}..{min(K.shape[0], i + 2)} "
                             "of K1 and of K2)")
    return K


def row_band(K: np.ndarray, i: int):
    """Segment i's gains (1-based) restricted to [left, self, right].

    Returns
    -------
    k_w, k_v : ndarray, shape (3,)
        Row i of K1 and of K2 at columns i-1, i, i+1; 0.0 where there is no neighbour.
    """
    n = K.shape[0]
    k_w = np.zeros(3)
    k_v = np.zeros(3)
    for s, j in enumerate((i - 2, i - 1, i)):
        if 0 <= j < n:
            k_w[s] = K[i - 1, j]
            k_v[s] = K[i - 1, n + j]
    return k_w, k_v


def from_row_bands(k_w_rows, k_v_rows) -> np.ndarray:
    """Inverse of :func:`row_band` over all segments: K of shape (N, 2N)."""
    k_w_rows = np.asarray(k_w_rows, dtype=float)
    k_v_rows = np.asarray(k_v_rows, dtype=float)
    n = k_w_rows.shape[0]
    K = np.zeros((n, 2 * n))
    for i in range(1, n + 1):
        for s, j in enumerate((i - 2, i - 1, i)):
            if 0 <= j < n:
                K[i - 1, j] = k_w_rows[i - 1, s]
                K[i - 1, n + j] = k_v_rows[i - 1, s]
    return K
