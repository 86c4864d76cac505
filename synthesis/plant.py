"""The regulator plant (8) of the paper and its closed loop under u = K x.

As printed::

    B1 = [B 0]      (2N x 4N)     B2 = B         (2N x N)
    C1 = [C; 0]     (3N x 2N)     D12 = [D; I]   (3N x N)
    D11 = [[D 0]; [0 0]]          (3N x 4N)

so the regulated output is ``z = [x + D (w1 + u); u]``. Only the first N
disturbance channels enter (columns N+1..4N of B1 and D11 are zero); they are
dropped by default, which changes neither the BMI (10) nor any H-infinity norm
(a zero column adds nothing to ``sigma_max``). ``D21 = [D I]`` is printed as
2N x 4N although ``[D I]`` is 2N x 3N; it belongs to the measurement channel,
which is the full state (C2 = I) here, and does not enter the state-feedback
BMI, so it is not modelled.

``sigma_max(D11) = 1``: the feedthrough alone bounds every closed-loop norm of
this plant from below by 1.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.errors import ParameterError
from sim.beam import state_space
from sim.params import ModelSpec

__all__ = ["RegulatorPlant", "paper_plant", "Weights", "weighted_plant"]


@dataclasses.dataclass(frozen=True)
class RegulatorPlant:
    """Continuous-time regulator plant ``x' = A x + B1 w + B2 u``, ``z = C1 x + D11 w + D12 u``.

    Attributes
    ----------
    A : (n, n)   B1 : (n, nw)   B2 : (n, m)   C1 : (nz, n)   D11 : (nz, nw)   D12 : (nz, m)
    spec : ModelSpec
    name : str
        What the plant is (``paper``, ``weighted``...), recorded in reports.
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    spec: ModelSpec
    name: str = "paper"

    def closed_loop(self, K: np.ndarray):
        """``(A + B2 K, B1, C1 + D12 K, D11)`` for u = K x."""
        K = np.asarray(K, dtype=float)
        return self.A + self.B2 @ K, self.B1, self.C1 + self.D12 @ K, self.D11

    @property
    def sizes(self):
        """(n states, nw disturbances, m inputs, nz outputs)."""
        return self.A.shape[0], self.B1.shape[1], self.B2.shape[1], self.C1.shape[0]


def paper_plant(spec: ModelSpec, drop_zero_columns: bool = True) -> RegulatorPlant:
    """The regulator plant (8) built on the beam model of ``spec``.

    Parameters
    ----------
    spec : ModelSpec
    drop_zero_columns : bool
        Drop the 3N all-zero disturbance columns of B1 and D11 (default).
    """
    A, B, C, D = state_space(spec)
    n = spec.n
    nx = 2 * n
    nw = n if drop_zero_columns else 4 * n
    B1 = np.zeros((nx, nw))
    B1[:, :n] = B
    C1 = np.vstack([C, np.zeros((n, nx))])
    D11 = np.zeros((3 * n, nw))
    D11[:nx, :n] = D
    D12 = np.vstack([D, np.eye(n)])
    return RegulatorPlant(A=A, B1=B1, B2=B.copy(), C1=C1, D11=D11, D12=D12, spec=spec, name="paper")


@dataclasses.dataclass(frozen=True)
class Weights:
    """Weights of the regulated output ``z = [wx w; wv w_dot; wu u]`` (+ ``D w`` if ``feedthrough``).

    Attributes
    ----------
    wx : float
        Weight on the displacements w (1/m).
    wv : float
        Weight on the velocities w_dot (s/m).
    wu : float
        Weight on the efforts u (s^2/m).
    feedthrough : bool
        Keep the paper's ``D w`` term in z (then ``gamma >= wv``); without it gamma
        measures how much the loop amplifies an acceleration disturbance.
    """

    wx: float = 1.0
    wv: float = 1.0
    wu: float = 1.0
    feedthrough: bool = False

    def __post_init__(self):
        for f in ("wx", "wv", "wu"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ParameterError(f"weights.{f}", v, "must be a finite number >= 0")
            object.__setattr__(self, f, float(v))
        if self.wx == 0 and self.wv == 0:
            raise ParameterError("weights", self.spec_string(), "wx and wv cannot both be 0 (nothing is regulated)")

    def spec_string(self) -> str:
        """The ``--weights`` syntax, e.g. ``x=1,v=1,u=1`` (``,D`` with the feedthrough)."""
        s = f"x={self.wx!r},v={self.wv!r},u={self.wu!r}"
        return s + (",D" if self.feedthrough else "")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def parse(cls, text: str) -> "Weights":
        """Parse ``x=1,v=0.5,u=0.1[,D]`` (missing keys keep their defaults)."""
        kw = {}
        for part in [p.strip() for p in str(text).split(",") if p.strip()]:
            if part in ("D", "feedthrough"):
                kw["feedthrough"] = True
                continue
            key, sep, val = part.partition("=")
            key = {"x": "wx", "v": "wv", "u": "wu"}.get(key.strip())
            if not sep or key is None:
                raise ParameterError("weights", text, f"bad item {part!r} (expected x=.., v=.., u=.. and optional D)")
            try:
                kw[key] = float(val)
            except ValueError:
                raise ParameterError("weights", text, f"{val!r} is not a number") from None
        return cls(**kw)


def weighted_plant(spec: ModelSpec, weights: Weights | None = None) -> RegulatorPlant:
    """Regulator plant with weighted outputs ``z = [wx w (+ D w); wv w_dot; wu u]``.

    The disturbance enters like the control, as an acceleration at every node
    (``B1 = B``, shape (2N, N)); ``z`` has 3N rows (displacements, velocities, efforts).
    """
    weights = Weights() if weights is None else weights
    A, B, C, D = state_space(spec)
    n = spec.n
    nx = 2 * n
    Wx = np.concatenate([np.full(n, weights.wx), np.full(n, weights.wv)])
    C1 = np.vstack([Wx[:, None] * C, np.zeros((n, nx))])
    D12 = np.vstack([np.zeros((nx, n)), weights.wu * np.eye(n)])
    D11 = np.zeros((3 * n, n))
    if weights.feedthrough:
        D11[:nx] = Wx[:, None] * D
        D12[:nx] = Wx[:, None] * D
    return RegulatorPlant(A=A, B1=B.copy(), B2=B.copy(), C1=C1, D11=D11, D12=D12, spec=spec, name="weighted")
