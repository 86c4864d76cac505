"""Small-amplitude frequencies of a plant, by modal projection (the rod's validation and study).

The plant is released from a small tip load; its N-point displacements are projected (least
squares) on the first four exact cantilever modes at the segment points, and omega_k is the
frequency of the best fit a cos(omega t) + b sin(omega t) + c to the k-th modal coordinate.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

from sim.modes import cantilever_frequencies, cantilever_mode, cantilever_roots

__all__ = ["modal_coordinates", "fit_frequency", "plant_frequencies", "timoshenko_factor"]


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


def plant_frequencies(plant, spec, T: float, modes=(1, 2), expect: float = 1.0):
    """Run ``plant`` open loop for T s; returns (omega_k fitted, omega_k exact) for ``modes``.

    ``expect``: the expected omega_k / omega_k(exact) (the fit searches within +-20 % of it; e.g.
    the added-mass factor in a fluid)."""
    steps = int(round(T / plant.dt))
    W = np.empty((steps + 1, spec.n))
    W[0] = plant.x[:spec.n]
    u = np.zeros(spec.n)
    for k in range(steps):
        W[k + 1] = plant.step(u)[:spec.n]
    t = plant.dt * np.arange(steps + 1)
    Q = modal_coordinates(W, spec)
    exact = cantilever_frequencies(spec.params, max(modes))
    return {k: (fit_frequency(t, Q[:, k - 1], expect * exact[k - 1]), float(exact[k - 1])) for k in modes}


def timoshenko_factor(params, k: int, shear_modulus: float | None = None, alpha: float = 27.0 / 28.0,
                      rotary: bool = True, shear: bool = True) -> float:
    """First-order rotary-inertia and shear factor omega_k / omega_k(Euler-Bernoulli) of the cantilever.

    Rayleigh's quotient on the exact Euler-Bernoulli mode phi_k, with the section's rotary inertia
    rho I phi'^2 in the kinetic energy and the shear compliance Q^2 / (alpha G A) (Q = EI phi''')
    in the strain energy, to first order in r^2 = I / A:

        omega / omega_EB = 1 - (r^2 / 2) (R_k [rotary] + (E / (alpha G)) S_k [shear]),
        R_k = int phi'^2 / int phi^2,   S_k = int phi'''^2 / int phi''^2.

    (For a sinusoidal mode R_k = S_k = beta_k^2, the textbook 1 - (beta r)^2 (1 + E / (alpha G)) / 2;
    the cantilever's modes differ from it at low k.) ``alpha``: the section's shear factor
    (PyElastica's 27/28).

    Parameters
    ----------
    params : sim.params.BeamParams
    k : int
        Mode number (1-based).
    shear_modulus : float, optional
        G, Pa (default E / 3).
    rotary, shear : bool
        Which correction to include.

    Returns
    -------
    float
        The factor (dimensionless, < 1).
    """
    G = params.E / 3.0 if shear_modulus is None else float(shear_modulus)
    L = params.L
    x = np.linspace(0.0, L, 20001)
    s = cantilever_roots(k)[k - 1:k]
    d = [cantilever_mode(s, x, L, deriv=j)[0] for j in range(4)]
    R = np.trapezoid(d[1] ** 2, x) / np.trapezoid(d[0] ** 2, x)
    S = np.trapezoid(d[3] ** 2, x) / np.trapezoid(d[2] ** 2, x)
    r2 = params.I / params.A_c
    return 1.0 - 0.5 * r2 * ((R if rotary else 0.0) + (params.E / (alpha * G) * S if shear else 0.0))
