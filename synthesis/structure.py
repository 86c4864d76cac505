"""The admissible set S of eq. (9): K = [K1 K2], both tridiagonal.

One validator (:func:`check_gain`) for every place that accepts a K, and the
parametrisation of S by its 6N - 4 free entries (row-major over K1's band, then
K2's band) that the solvers optimise over. numpy only.
"""

from __future__ import annotations

import numpy as np

from common.errors import StructureError

__all__ = ["band_mask", "structure_mask", "free_index", "n_free", "pack", "unpack",
           "check_gain", "project", "row_band", "from_row_bands", "diagonal_mask", "full_mask",
           "check_fallback"]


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


def check_fallback(K, fallback: dict, k_max: float | None = None) -> dict:
    """The one validator of the fallback rows (``arm.degraded``) that go with a nominal K.

    Parameters
    ----------
    K : ndarray, shape (N, 2N)
        Nominal gain in S.
    fallback : dict
        ``fallback_left``, ``fallback_right``, ``fallback_both`` -> ndarray, shape (N, 2N);
        array row i-1 holds segment i.
    k_max : float, optional
        Bound on every entry of K and of the fallback matrices.

    Returns
    -------
    dict
        The three matrices as float arrays.

    Raises
    ------
    StructureError
        Naming the matrix and the first offending entry (1-based row, column): a shape, a
        non-finite entry, an entry outside S, a nonzero entry for the lost neighbour, an end row
        that breaks the conventions, or an entry beyond k_max.
    """
    K = check_gain(K)
    n = K.shape[0]
    keys = ("fallback_left", "fallback_right", "fallback_both")
    missing = [k for k in keys if k not in fallback]
    if missing:
        raise StructureError(f"{missing[0]} is missing (a set with fallback rows holds all of {', '.join(keys)})")
    out = {k: check_gain(fallback[k], n, name=k) for k in keys}
    lost = {"fallback_left": (-1,), "fallback_right": (1,), "fallback_both": (-1, 1)}
    for k in keys:
        F = out[k]
        for i in range(n):
            for d in lost[k]:
                c = i + d
                if 0 <= c < n:
                    for cc in (c, n + c):
                        if F[i, cc] != 0.0:
                            raise StructureError(f"{k}[{i + 1},{cc + 1}]={F[i, cc]!r}: the entry for the lost "
                                                 f"neighbour {c + 1} of segment {i + 1} must be exactly 0.0")
    for k, i, want, what in (("fallback_left", 0, K[0], "its nominal row (segment 1 has no left neighbour)"),
                             ("fallback_right", n - 1, K[n - 1],
                              f"its nominal row (segment {n} has no right neighbour)"),
                             ("fallback_both", 0, out["fallback_right"][0], "its fallback_right row"),
                             ("fallback_both", n - 1, out["fallback_left"][n - 1], "its fallback_left row")):
        bad = np.nonzero(out[k][i] != want)[0]
        if bad.size:
            c = bad[0]
            raise StructureError(f"{k}[{i + 1},{c + 1}]={out[k][i, c]!r}: segment {i + 1}'s {k} row must equal {what}")
    if k_max is not None:
        for k, F in (("K", K),) + tuple(out.items()):
            big = np.abs(F) > k_max
            if big.any():
                i, c = np.argwhere(big)[0]
                raise StructureError(f"{k}[{i + 1},{c + 1}]={F[i, c]!r} exceeds the bound k_max={k_max!r}")
    return out
