"""Small-amplitude frequencies of a plant, by modal projection (the rod's validation and study).

The plant is released from a small tip load; its N-point displacements are projected (least
squares) on the first four exact cantilever modes at the segment points, and omega_k is the
frequency of the best fit a cos(omega t) + b sin(omega t) + c to the k-th modal coordinate.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

from sim.modes import cantilever_frequencies, cantilever_mode, cantilever_roots

__all__ = ["modal_coordinates", "fit_frequency", "plant_frequencies"]


def modal_coordinates(W, spec, n_modes: int = 4):
    """Modal coordinates (K, n_modes) of displacements W (K, N) at the segment points."""
    x = spec.h * np.arange(1, spec.n + 1)
    phi = cantilever_mode(cantilever_roots(n_modes), x, spec.params.L)      # (M, N)
    return np.linalg.lstsq(phi.T, W.T, rcond=None)[0].T


def fit_frequency(t, q, guess: float) -> float:
    """omega (rad/s) of the least-squares fit a cos(omega t) + b sin(omega t) + c to q(t)."""
    def resid(w):
        M = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
        c = np.linalg.lstsq(M, q, rcond=None)[0]
        return float(np.sum((M @ c - q) ** 2))
    r = scipy.optimize.minimize_scalar(resid, bounds=(0.8 * guess, 1.2 * guess), method="bounded",
                                       options={"xatol": 1e-10 * guess})
    return float(r.x)


def plant_frequencies(plant, spec, T: float, modes=(1, 2)):
    """Run ``plant`` open loop for T s; returns (omega_k fitted, omega_k exact) for ``modes``."""
    steps = int(round(T / plant.dt))
    W = np.empty((steps + 1, spec.n))
    W[0] = plant.x[:spec.n]
    u = np.zeros(spec.n)
    for k in range(steps):
        W[k + 1] = plant.step(u)[:spec.n]
    t = plant.dt * np.arange(steps + 1)
    Q = modal_coordinates(W, spec)
    exact = cantilever_frequencies(spec.params, max(modes))
    return {k: (fit_frequency(t, Q[:, k - 1], exact[k - 1]), float(exact[k - 1])) for k in modes}
