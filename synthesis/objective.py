"""What a design method minimises: :class:`Objective` (plant, weights, continuous or ZOH, delay).

:func:`objective_for` maps a method to its objective; :meth:`Objective.gamma` is the certified
H-infinity figure of a gain, recomputed from K, that every report and check prints.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from common.errors import ParameterError
from sim.params import ModelSpec
from synthesis.defaults import DEFAULT_RATE_HZ, DEFAULT_WEIGHTS
from synthesis.nonsmooth import GainMap, HinfObjective
from synthesis.plant import Weights, paper_plant, weighted_plant
from synthesis.sampled import sampled_problem

__all__ = ["Objective", "objective_for"]


@dataclasses.dataclass(frozen=True)
class Objective:
    """What a method minimises: the plant, the weights, continuous or ZOH (dt), delay.

    ``weights`` None means the paper's plant (8).
    """

    weights: Weights | None
    dt: float | None
    delay: bool = False

    def describe(self) -> str:
        plant = "paper plant (8)" if self.weights is None else f"weighted plant ({self.weights.spec_string()})"
        if self.dt is None:
            return f"continuous H-inf norm of the {plant}"
        return (f"discrete H-inf norm of the ZOH {plant} at dt={self.dt!r} s"
                + (", neighbours' terms one sample late" if self.delay else ""))

    def to_dict(self) -> dict:
        return {"weights": None if self.weights is None else self.weights.spec_string(), "dt": self.dt,
                "delay": self.delay, "description": self.describe()}

    @classmethod
    def from_dict(cls, d) -> "Objective":
        w = d.get("weights")
        return cls(None if w in (None, "paper") else Weights.parse(w), d.get("dt"), bool(d.get("delay", False)))

    def plant(self, spec: ModelSpec):
        return paper_plant(spec) if self.weights is None else weighted_plant(spec, self.weights)

    def gamma(self, spec: ModelSpec, K, *, method: str = "bbbs") -> float:
        """Certified objective norm of K (recomputed from K)."""
        plant = self.plant(spec)
        K = np.asarray(K, dtype=float)
        gmap = GainMap(spec.n, np.ones_like(K, dtype=bool), delay=self.delay)
        if self.dt is None:
            obj = HinfObjective.from_plant(plant, gmap, method=method)
        else:
            obj = sampled_problem(plant, self.dt, mask=np.ones_like(K, dtype=bool), delay=self.delay, method=method)
        return obj.certify(gmap.theta(K), method=method, tol=1e-9)


def _weights(text):
    if text is None or text == "paper":
        return None
    return text if isinstance(text, Weights) else Weights.parse(text)


def objective_for(method: str, *, weights=None, rate_hz: float = DEFAULT_RATE_HZ, delay: bool = False) -> Objective:
    """The H-infinity objective of a method: sampled -> ZOH weighted plant; settle -> the same
    figure (it minimises a settling cost, this is the norm reported beside it); nonsmooth ->
    continuous (paper plant unless weights are given); alg1-3 -> the paper's plant."""
    if method in ("sampled", "settle", "fault_tolerant"):
        return Objective(_weights(DEFAULT_WEIGHTS if weights is None else weights), 1.0 / rate_hz, delay)
    if delay:
        raise ParameterError("delay", True, "the neighbour delay applies to the sampled-loop methods "
                                            f"(settle, sampled) only, not {method!r}")
    if method == "nonsmooth":
        return Objective(_weights(weights), None)
    if weights not in (None, "paper"):
        raise ParameterError("weights", weights, f"method {method!r} designs for the paper's plant (8) only")
    return Objective(None, None)
