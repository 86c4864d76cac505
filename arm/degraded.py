"""The degraded loop: which row of K each segment applies when some segments are dead.

The one home of the mapping "set of dead segments -> the rows in force", shared by the
synthesis (design and check), the offline replay and the segment node. numpy only.

A gain set holds, besides the nominal ``K = [K1 K2]`` (shape (N, 2N)), up to three fallback
matrices of the same shape (array row i-1 holds segment i, segments numbered 1..N):

* ``fallback_left``: row i is segment i's row when its left neighbour i-1 is lost (its
  entries for i-1 are exactly 0.0);
* ``fallback_right``: the same when its right neighbour i+1 is lost;
* ``fallback_both``: the same when both neighbours are lost (only the own entries remain).

At the ends: ``fallback_left`` of segment 1 and ``fallback_right`` of segment N equal the
nominal rows (there is no such neighbour to lose); ``fallback_both`` of segment 1 equals its
``fallback_right``, of segment N its ``fallback_left``.

The rows in force for a set D of dead segments: row j = 0 for j in D; a live segment i whose
left neighbour is dead uses ``fallback_left``, whose right neighbour is dead ``fallback_right``,
both ``fallback_both``; every other segment its nominal row. Without fallback rows (format 1)
a live segment drops the lost neighbour's terms from its nominal row (u = 0 for the dead
segment, its neighbours drop its terms), which is what the nodes do today.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FALLBACK_KEYS", "ROW_KINDS", "row_kind", "rows_in_force", "dropped_terms_rows",
           "row_band_in_force", "ROW_CODES", "MODE_FRAMES", "mode_kind", "gain_of_rows"]

#: Names of the fallback matrices (``K.npz`` keys), in the order left, right, both.
FALLBACK_KEYS = ("fallback_left", "fallback_right", "fallback_both")
#: What a segment applies: its nominal row, a fallback row, or nothing (dead).
ROW_KINDS = ("nominal", "left_lost", "right_lost", "both_lost", "dead")


def _dead_set(dead, n):
    d = frozenset(int(j) for j in dead)
    for j in d:
        if not 1 <= j <= n:
            raise ValueError(f"dead segment {j} is outside [1, {n}]")
    return d


def row_kind(i: int, n: int, dead) -> str:
    """Which row segment i (1-based) applies when the segments in ``dead`` are dead.

    Parameters
    ----------
    i : int
        Segment, 1..N.
    n : int
        N segments.
    dead : iterable of int
        Dead segments (1-based).

    Returns
    -------
    str
        One of :data:`ROW_KINDS`.
    """
    d = _dead_set(dead, n)
    if i in d:
        return "dead"
    left = i > 1 and (i - 1) in d
    right = i < n and (i + 1) in d
    if left and right:
        return "both_lost"
    if left:
        return "left_lost"
    if right:
        return "right_lost"
    return "nominal"


def dropped_terms_rows(K) -> dict:
    """The fallback rows a format-1 set implies: the nominal rows with the lost neighbour's terms
    dropped (the degraded loop without reconfiguration), with the end conventions above.

    Parameters
    ----------
    K : ndarray, shape (N, 2N)

    Returns
    -------
    dict
        :data:`FALLBACK_KEYS` -> ndarray, shape (N, 2N).
    """
    K = np.asarray(K, dtype=float)
    n = K.shape[0]
    fl, fr = K.copy(), K.copy()
    for i in range(1, n):                       # 0-based rows 1..n-1 have a left neighbour
        fl[i, i - 1] = 0.0
        fl[i, n + i - 1] = 0.0
    for i in range(n - 1):                      # rows 0..n-2 have a right neighbour
        fr[i, i + 1] = 0.0
        fr[i, n + i + 1] = 0.0
    fb = fl.copy()
    for i in range(n - 1):
        fb[i, i + 1] = 0.0
        fb[i, n + i + 1] = 0.0
    return {"fallback_left": fl, "fallback_right": fr, "fallback_both": fb}


def rows_in_force(K, dead, fallback: dict | None = None) -> np.ndarray:
    """The gain the arm runs with the segments in ``dead`` dead.

    Parameters
    ----------
    K : ndarray, shape (N, 2N)
        Nominal gain, u (m/s^2) per (m, m/s).
    dead : iterable of int
        Dead segments, 1-based (may be empty: the nominal loop).
    fallback : dict, optional
        :data:`FALLBACK_KEYS` -> ndarray (N, 2N). None (format 1): the nominal rows with the
        dead segments' terms dropped.

    Returns
    -------
    ndarray, shape (N, 2N)
        Row j-1 is 0 for a dead segment j; the columns of dead segments are 0 in every row.
    """
    K = np.asarray(K, dtype=float)
    n = K.shape[0]
    d = _dead_set(dead, n)
    if not d:
        return K.copy()
    fb = dropped_terms_rows(K) if fallback is None else fallback
    src = {"nominal": K, "left_lost": fb["fallback_left"], "right_lost": fb["fallback_right"],
           "both_lost": fb["fallback_both"]}
    out = K.copy()
    for i in range(1, n + 1):
        kind = row_kind(i, n, d)
        out[i - 1] = 0.0 if kind == "dead" else src[kind][i - 1]
    cols = np.array(sorted(d)) - 1
    out[:, cols] = 0.0
    out[:, n + cols] = 0.0
    return out


def row_band_in_force(bands: dict, left_alive: bool, right_alive: bool):
    """One segment's view: the ``(k_w, k_v)`` band it applies given which neighbours are alive.

    Parameters
    ----------
    bands : dict
        ``"nominal"`` -> (k_w, k_v) and, where the segment holds fallback rows,
        ``"left_lost"``, ``"right_lost"``, ``"both_lost"`` -> (k_w, k_v); each a 3-sequence
        [left, self, right] (1/s^2 and 1/s).
    left_alive, right_alive : bool
        Whether the neighbour's state is available (pass True at an end of the arm, where the
        neighbour does not exist).

    Returns
    -------
    (k_w, k_v) : tuple of list of float
        With the lost neighbours' terms 0.0 (dropped from the nominal row when the segment holds
        no fallback rows).
    """
    kind = ("nominal" if left_alive and right_alive else "both_lost" if not (left_alive or right_alive)
            else "left_lost" if not left_alive else "right_lost")
    k_w, k_v = bands.get(kind, bands["nominal"])
    k_w, k_v = [float(v) for v in k_w], [float(v) for v in k_v]
    if not left_alive:
        k_w[0] = k_v[0] = 0.0
    if not right_alive:
        k_w[2] = k_v[2] = 0.0
    return k_w, k_v


#: Row codes recorded per segment per step in ``run.npz`` (array ``rows``, shape (K, N)): the
#: row a segment's command was computed with (its mode), or what the simulator applied in place
#: of a command (``zero``: none in time, u = 0; ``reused``: real time, the previous command).
ROW_CODES = {"nominal": 0, "left_lost": 1, "right_lost": 2, "both_lost": 3, "zero": 4, "reused": 5}

#: ``header.frame_id`` of a command computed with each row (the nominal row leaves it empty).
MODE_FRAMES = {"nominal": "", "left_lost": "left_lost", "right_lost": "right_lost", "both_lost": "both_lost"}


def mode_kind(left_alive: bool, right_alive: bool) -> str:
    """The row kind (``nominal``, ``left_lost``, ``right_lost``, ``both_lost``) for a segment's view."""
    if left_alive and right_alive:
        return "nominal"
    if not (left_alive or right_alive):
        return "both_lost"
    return "left_lost" if not left_alive else "right_lost"


def gain_of_rows(K, codes, fallback: dict | None = None) -> np.ndarray:
    """The gain one step ran with, from the row codes of its N segments.

    Parameters
    ----------
    K : ndarray, shape (N, 2N)
        Nominal gain.
    codes : sequence of int, length N
        :data:`ROW_CODES` per segment (``reused`` counts as nominal: real time only).
    fallback : dict, optional
        The set's fallback matrices; None: the nominal rows with the lost terms dropped
        (:func:`dropped_terms_rows`), as a segment without fallback rows computes.

    Returns
    -------
    ndarray, shape (N, 2N)
    """
    K = np.asarray(K, dtype=float)
    fb = dropped_terms_rows(K) if fallback is None else fallback
    src = {0: K, 1: fb["fallback_left"], 2: fb["fallback_right"], 3: fb["fallback_both"], 5: K}
    out = np.empty_like(K)
    for i, c in enumerate(codes):
        c = int(c)
        if c == ROW_CODES["zero"]:
            out[i] = 0.0
        elif c in src:
            out[i] = src[c][i]
        else:
            raise ValueError(f"row code {c} of segment {i + 1} is not one of {sorted(ROW_CODES.values())}")
    return out
