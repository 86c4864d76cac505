"""The controllability LMI (11) ``A'P + PA - B2 B2' < 0``, ``P > 0``: the P0 of the paper's initialisation.

:func:`controllability_p0` solves it in closed form around the beam's energy matrix, or as an
SDP (:func:`synthesis.sdp.solve_sdp`).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from common.errors import ParameterError, SolverError
from sim.beam import mass_weights
from synthesis.bmi import sym
from synthesis.sdp import choose_solver, solve_sdp

__all__ = ["controllability_p0"]


def controllability_p0(plant, *, method: str = "energy", eps: float = 0.25, t_factor: float = 2.0,
                       solver: str = "auto", margin: float = 1e-6, budget: float | None = None) -> tuple:
    """A solution P0 > 0 of the controllability LMI (11) ``A'P + PA - B2 B2' < 0``.

    (11) does not fix the scale of P: with P a solution so is ``tP`` for 0 < t <= 1, and
    ``P + sE`` for s >= 0, E the beam's energy matrix (``A'E + EA <= 0``). The choice:

    ``method="energy"`` (default): ``P0 = t E + eps X``, ``E = diag(M S, M)``,
    ``X = [[0, M], [M, 0]]`` (M the mass weights, S the stiffness ``-A21``). For the
    undamped beam ``A'P0 + P0 A - B B' = diag(-2 eps M S, (2 eps M - I))``, negative for
    0 < eps < 1/2; eps = 1/4 centres it. P0 > 0 needs ``t > eps rho`` with
    ``rho = max(-eig(X, E))`` (= 1/omega_1 for the paper's beam); ``t = t_factor eps rho``
    with t_factor = 2 keeps P0 between 1x and 3x the energy metric ``eps rho E``. The
    cross term eps X is what makes (10) feasible with P0: ker(B'P0) is then dissipative.

    ``method="sdp"``: the literal LMI (11) with margin, normalised by ``trace P = n``.

    Returns
    -------
    P0 : ndarray, shape (n, n)
    info : dict
        ``lmi11_max_eig`` (max eigenvalue of A'P0 + P0 A - B B', < 0), ``p0_min_eig``.
    """
    A, B = plant.A, plant.B2
    n = A.shape[0]
    if method == "energy":
        if not 0 < eps < 0.5:
            raise ParameterError("p0_eps", eps, "must be in (0, 1/2)")
        if not t_factor > 1:
            raise ParameterError("p0_t_factor", t_factor, "must be > 1")
        nn = n // 2
        Mw = np.diag(mass_weights(nn, plant.spec.bc))
        S = -A[nn:, :nn]
        E = np.block([[sym(Mw @ S), np.zeros((nn, nn))], [np.zeros((nn, nn)), Mw]])
        X = np.block([[np.zeros((nn, nn)), Mw], [Mw, np.zeros((nn, nn))]])
        rho = float(np.max(-scipy.linalg.eigvalsh(X, E)))
        t = t_factor * eps * rho
        P0 = t * E + eps * X
        info = {"method": "energy", "eps": eps, "t": t, "rho": rho}
    elif method == "sdp":
        import cvxpy as cp      # heavy (about 1 s): only the SDP method needs it
        # Constants
        BB = B @ B.T
        solver_r = choose_solver(solver, n, n * (n + 1) // 2)
        # Variables
        P = cp.Variable((n, n), symmetric=True)
        # Objective: feasibility with the trace normalisation
        objective = cp.Minimize(0)
        # Constraints
        PA = P @ A
        constraints = [PA + PA.T - BB << -margin * np.eye(n), P >> margin * np.eye(n), cp.trace(P) == n]
        prob = cp.Problem(objective, constraints)
        info = solve_sdp(prob, solver_r, "LMI (11)", n, n * (n + 1) // 2, 0, budget)
        P0 = sym(np.asarray(P.value))
        info["method"] = "sdp"
    else:
        raise ParameterError("p0", method, "must be 'energy' or 'sdp'")
    PA = P0 @ A
    info["lmi11_max_eig"] = float(np.linalg.eigvalsh(sym(PA + PA.T - B @ B.T)).max())
    info["p0_min_eig"] = float(np.linalg.eigvalsh(P0).min())
    if not (info["lmi11_max_eig"] < 0 and info["p0_min_eig"] > 0):
        raise SolverError(f"LMI (11): P0 ({method}) does not satisfy it: max eig "
                          f"{info['lmi11_max_eig']:.3g}, min eig(P0) {info['p0_min_eig']:.3g}")
    return P0, info
