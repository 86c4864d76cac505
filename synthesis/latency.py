"""Which command latency a design holds: the sampled loop with a uniform command latency tau.

The segment nodes compute u_k = K x_k from the sensors of t_k; the command reaches the actuator
tau s into the period, which holds the previous command until then (the simulator's real-time
mode, docs/GRAPH.md "Real time"). Over one period, with G(tau) = expm(A (dt - tau)) Bd(tau) and
Bd(s) = int_0^s expm(A sigma) dsigma B (:meth:`sim.plant.LinearPlant.prepare_switch_grid`)::

    x_k+1 = Ad x_k + Bd u_k + G(tau) (u_k-1 - u_k),   u_k = K x_k,

so the state [x_k; u_k-1] moves with ``[[Ad + (Bd - G) K, G], [K, 0]]``. tau = 0 (G = 0) is the
plain loop ``Ad + Bd K`` (and N zero eigenvalues); tau = dt (G = Bd) is the one-step delay
``x_k+1 = Ad x_k + Bd K x_k-1``. :func:`tolerated_latency` is the largest tau in [0, dt] up to
which the loop stays stable (spectral radius < 1). Nominal loop only (every segment on its
nominal row, the same latency for all). numpy/scipy only.
"""

from __future__ import annotations

import math

import numpy as np

from common.errors import ParameterError
from sim.beam import state_space
from sim.simulate import zoh

__all__ = ["latency_input_matrix", "latency_loop", "latency_radius", "tolerated_latency", "design_latency",
           "latency_text"]


def _check_tau(tau, dt):
    if not (isinstance(tau, (int, float)) and not isinstance(tau, bool) and 0.0 <= tau <= dt):
        raise ParameterError("tau", tau, f"command latency must be in [0, dt = {dt:g}] s")
    return float(tau)


def latency_input_matrix(A, B, dt: float, tau: float) -> np.ndarray:
    """G(tau) = expm(A (dt - tau)) Bd(tau), shape (2N, N): what the held command contributes per unit
    of (u_k-1 - u_k) when the new one arrives tau s into the period."""
    tau = _check_tau(tau, dt)
    if tau == 0.0:
        return np.zeros(np.shape(B))
    E_tau, Bd_tau = zoh(A, B, tau)
    if tau == dt:
        return Bd_tau
    return zoh(A, B, dt - tau)[0] @ Bd_tau


def latency_loop(Ad, Bd, G, K) -> np.ndarray:
    """The loop with the command latency of ``G``, shape (2N + N, 2N + N), state [x_k; u_k-1]."""
    K = np.asarray(K, dtype=float)
    m = K.shape[0]
    return np.block([[Ad + (Bd - G) @ K, G], [K, np.zeros((m, m))]])


def latency_radius(A, B, K, dt: float, tau: float, Ad=None, Bd=None) -> float:
    """Spectral radius of :func:`latency_loop` at latency tau (s); Ad, Bd: the ZOH of dt (optional)."""
    if Ad is None or Bd is None:
        Ad, Bd = zoh(A, B, dt)
    M = latency_loop(Ad, Bd, latency_input_matrix(A, B, dt, tau), K)
    return float(np.abs(np.linalg.eigvals(M)).max())


def tolerated_latency(A, B, K, dt: float, *, scan: int = 20, tol: float = 1e-6) -> dict:
    """The largest uniform command latency in [0, dt] up to which the loop stays stable.

    The radius is scanned at ``scan + 1`` latencies in [0, dt]; the first stable -> unstable step
    is bisected to ``tol`` s.

    Returns
    -------
    dict
        ``tau_max_s`` (0 when the loop is unstable without latency; dt when it is stable over the
        whole period: ``holds_period``), ``rho_0``, ``rho_dt`` (the radii at 0 and dt),
        ``holds_period`` (bool).
    """
    Ad, Bd = zoh(A, B, dt)

    def rho(t):
        return latency_radius(A, B, K, dt, min(max(t, 0.0), dt), Ad, Bd)
    taus = np.linspace(0.0, dt, scan + 1)
    radii = [rho(float(t)) for t in taus]
    out = {"rho_0": radii[0], "rho_dt": radii[-1], "dt_s": dt}
    if radii[0] >= 1.0:
        return {**out, "tau_max_s": 0.0, "holds_period": False}
    bad = next((j for j, r in enumerate(radii) if r >= 1.0), None)
    if bad is None:
        return {**out, "tau_max_s": dt, "holds_period": True}
    lo, hi = float(taus[bad - 1]), float(taus[bad])
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rho(mid) < 1.0 else (lo, mid)
    return {**out, "tau_max_s": lo, "holds_period": False}


def design_latency(spec, K, rate_hz: float) -> dict:
    """:func:`tolerated_latency` of the nominal gain K (N, 2N) on the model ``spec`` at ``rate_hz``."""
    rate = float(rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise ParameterError("rate_hz", rate_hz, "must be > 0 (Hz)")
    A, B, _, _ = state_space(spec)
    return {"n": spec.n, "rate_hz": rate, **tolerated_latency(A, B, np.asarray(K, dtype=float), 1.0 / rate)}


def latency_text(r: dict) -> str:
    """One labelled line of :func:`design_latency`'s result (``python -m synthesis check``)."""
    dt_ms = r["dt_s"] * 1e3
    held = (f"stable over the whole {dt_ms:g} ms period" if r["holds_period"]
            else "unstable at any latency" if r["tau_max_s"] == 0.0
            else f"stable up to {r['tau_max_s'] * 1e3:.2f} ms of the {dt_ms:g} ms period")
    return (f"nominal loop, uniform command latency: {held} at {r['rate_hz']:g} Hz (spectral radius "
            f"{r['rho_0']:.4f} at 0, {r['rho_dt']:.4f} at one period)")
