"""The control law of one segment: its row of K applied to its own and its neighbours' states.

Segment i computes

    u_i = k_w[0] w_{i-1} + k_w[1] w_i + k_w[2] w_{i+1}
        + k_v[0] v_{i-1} + k_v[1] v_i + k_v[2] v_{i+1}

(row i of K1 and K2 at columns i-1, i, i+1; ``synthesis.structure.row_band``), then clips it to
the actuator limit. A neighbour that is absent (the arm's ends, or a neighbour declared silent)
contributes nothing: its terms are dropped from the row, which is the degraded loop the synthesis
report analyses. Pure Python floats, no numpy: one call costs about a microsecond.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.errors import ParameterError

__all__ = ["SegmentLaw", "Command"]


@dataclass(frozen=True)
class Command:
    """One step's output of :meth:`SegmentLaw.command`.

    Attributes
    ----------
    u : float
        Applied command, m/s^2 (after saturation).
    u_raw : float
        Unsaturated value of the row, m/s^2.
    saturated : bool
        ``|u_raw| > u_max``.
    dropped : tuple of str
        Which neighbour terms were left out (``"left"``, ``"right"``) although the gain is non-zero
        and the neighbour exists on the arm.
    """

    u: float
    u_raw: float
    saturated: bool
    dropped: tuple = ()


@dataclass(frozen=True)
class SegmentLaw:
    """Row i of K = [K1 K2] restricted to its band, with an actuator limit.

    Parameters
    ----------
    k_w : sequence of 3 float
        Row i of K1 at columns [i-1, i, i+1], 1/s^2.
    k_v : sequence of 3 float
        Row i of K2 at the same columns, 1/s.
    index : int
        1-based segment index i.
    n : int
        Number of segments N.
    u_max : float
        Actuator limit |u_i| <= u_max, m/s^2 (``inf`` for none).
    """

    k_w: tuple
    k_v: tuple
    index: int
    n: int
    u_max: float = math.inf

    def __post_init__(self):
        for name in ("k_w", "k_v"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ParameterError(name, getattr(self, name), "must be 3 finite numbers [left, self, right]")
            object.__setattr__(self, name, v)
        if not 1 <= self.index <= self.n:
            raise ParameterError("segment_index", self.index, f"must be in [1, {self.n}]")
        u_max = float(self.u_max)
        if math.isnan(u_max) or u_max <= 0:
            raise ParameterError("u_max", self.u_max, "actuator limit must be > 0 (m/s^2; inf for none)")
        object.__setattr__(self, "u_max", u_max)

    @property
    def has_left(self) -> bool:
        return self.index > 1

    @property
    def has_right(self) -> bool:
        return self.index < self.n

    def neighbours(self) -> tuple:
        """1-based indices of the neighbours this segment listens to (one or two)."""
        return tuple(j for j, ok in ((self.index - 1, self.has_left), (self.index + 1, self.has_right)) if ok)

    def command(self, w: float, v: float, left=None, right=None) -> Command:
        """u_i for one step.

        Parameters
        ----------
        w, v : float
            Own displacement (m) and velocity (m/s) at t_k.
        left, right : (float, float) or None
            Neighbour's (w, v) at t_k; None when absent (end of the arm or silent neighbour).
        """
        kw, kv = self.k_w, self.k_v
        # Same association order as row i of K @ x (columns left, self, right for K1, then for K2),
        # so the distributed sum matches the offline matrix product to rounding.
        dropped = []
        terms_w = [0.0, kw[1] * w, 0.0]
        terms_v = [0.0, kv[1] * v, 0.0]
        if left is not None and self.has_left:
            terms_w[0] = kw[0] * left[0]
            terms_v[0] = kv[0] * left[1]
        elif self.has_left and (kw[0] != 0.0 or kv[0] != 0.0):
            dropped.append("left")
        if right is not None and self.has_right:
            terms_w[2] = kw[2] * right[0]
            terms_v[2] = kv[2] * right[1]
        elif self.has_right and (kw[2] != 0.0 or kv[2] != 0.0):
            dropped.append("right")
        u_raw = ((terms_w[0] + terms_w[1]) + terms_w[2]) + ((terms_v[0] + terms_v[1]) + terms_v[2])
        sat = abs(u_raw) > self.u_max
        u = math.copysign(self.u_max, u_raw) if sat else u_raw
        return Command(u=u, u_raw=u_raw, saturated=sat, dropped=tuple(dropped))
