"""The result every design method returns, so the CLI, the report and the tables treat them alike."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["DesignResult", "HistoryEntry"]


@dataclasses.dataclass
class HistoryEntry:
    """One half-step (or iteration) of an iterative method.

    Attributes
    ----------
    iteration : int
    step : str
        What was solved: ``"K"``, ``"P"``, ``"init-row-7"``, ``"lbfgs"``...
    gamma_lmi : float
        The LMI bound of this iterate (what the paper plots), or nan where the step has none.
    gamma_certified : float
        The closed-loop H-infinity norm of this iterate's K (``synthesis.hinf``), inf if unstable.
    wall_time_s : float
        Time since the method started, s.
    """

    iteration: int
    step: str
    gamma_lmi: float
    gamma_certified: float
    wall_time_s: float

    def to_dict(self):
        return dataclasses.asdict(self)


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
    message : str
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
