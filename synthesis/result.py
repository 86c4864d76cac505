"""The result every design method returns, so the CLI, the report and the tables treat them alike."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["DesignResult", "HistoryEntry", "HISTORY_QUANTITIES"]


#: The content fields of a history entry; an entry holds those its method computes (the others nan).
HISTORY_QUANTITIES = {
    "gamma_lmi": "the LMI bound of the iterate (what the paper plots)",
    "gamma_certified": "the closed-loop H-inf norm of the iterate's K, certified (synthesis.hinf)",
    "gamma_search": "the H-inf norm of the iterate's objective plant by the search's norm and tolerance "
                    "(options search_norm, search_tol)",
    "settling_cost": "the time-weighted settling cost J of the iterate's ZOH loop from eq. (14) "
                     "(synthesis.sampled.SettlingObjective; one scale for every start)",
    "settling_cost_ratio": "J of the iterate / J of its start (what the search minimises; each start "
                           "scaled by its own start)",
}


@dataclasses.dataclass
class HistoryEntry:
    """One half-step (or iteration) of an iterative method.

    Each content field is named after what it holds (:data:`HISTORY_QUANTITIES`); a method fills
    the ones it computes and leaves the others nan, and :meth:`to_dict` leaves those out.

    Attributes
    ----------
    iteration : int
        Iteration within the start (or the algorithm's iteration).
    step : str
        What was solved: ``"K"``, ``"P"``, ``"init-row-7"``, ``"lbfgs-start0"``...
    gamma_lmi : float
        The LMI bound of this iterate (what the paper plots), or nan where the step has none.
    gamma_certified : float
        The certified closed-loop H-infinity norm of this iterate's K, inf if unstable, nan if
        not computed.
    wall_time_s : float
        Time since the method started, s.
    start : int or None
        Index of the start of a multi-start search.
    gamma_search : float
        H-infinity norm of the objective by the search's norm (nonsmooth, sampled), or nan.
    settling_cost : float
        Settling cost J of the iterate (settle, fault_tolerant), or nan; inf if unstable.
    settling_cost_ratio : float
        J / J(start of this search), or nan.
    """

    iteration: int
    step: str
    gamma_lmi: float = math.nan
    gamma_certified: float = math.nan
    wall_time_s: float = 0.0
    start: int | None = None
    gamma_search: float = math.nan
    settling_cost: float = math.nan
    settling_cost_ratio: float = math.nan

    def to_dict(self):
        """The fields with content: ``iteration``, ``step``, ``wall_time_s``, ``start`` if set, and
        the quantities this method computed (not nan)."""
        d = {"iteration": self.iteration, "step": self.step}
        if self.start is not None:
            d["start"] = self.start
        for k in HISTORY_QUANTITIES:
            v = getattr(self, k)
            if not (isinstance(v, float) and math.isnan(v)):
                d[k] = v
        d["wall_time_s"] = self.wall_time_s
        return d


@dataclasses.dataclass
class DesignResult:
    """Outcome of a design method.

    Attributes
    ----------
    K : ndarray, shape (N, 2N)
        Final gain (in S unless the method was asked for another pattern).
    method : str
    gamma_certified : float
        H-infinity norm of the method's objective plant with the final K, recomputed from K.
    gamma_lmi : float or None
        The method's own LMI bound of the final iterate, where it has one.
    iterations : int
    history : list of HistoryEntry
    wall_time_s : float
    options : dict
        Every choice the method made (tolerances, solver, seeds, ...), for the report.
    converged : bool
        True only if the optimiser's own convergence test passed (for a multi-start search:
        in every start); an iteration or time limit gives False.
    message : str
        Why it stopped (the optimiser's message, per start).
    fallback : dict or None
        Fallback rows (``arm.degraded.FALLBACK_KEYS`` -> ndarray (N, 2N)) of a fault-tolerant
        design; None otherwise.
    """

    K: np.ndarray
    method: str
    gamma_certified: float
    gamma_lmi: float | None = None
    iterations: int = 0
    history: list = dataclasses.field(default_factory=list)
    wall_time_s: float = 0.0
    options: dict = dataclasses.field(default_factory=dict)
    converged: bool = True
    message: str = ""
    fallback: dict | None = None
