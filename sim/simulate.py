"""Exact zero-order-hold simulation of the beam, open loop and with u = K x.

The closed loop is the sampled-data loop a segment node runs: the state is
sampled at t_k = k dt, ``u_k = K x_k`` is held over [t_k, t_k+1), and the beam
evolves exactly in between (matrix exponential of the augmented system).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass

import io
import math

import numpy as np
import scipy.linalg

from common.atomic import atomic_file
from sim.beam import node_positions, state_space
from common.errors import ParameterError, SolverError
from sim.params import ModelSpec

__all__ = ["zoh", "paper_initial_condition", "simulate", "simulate_ivp", "max_relative_difference",
           "Trajectory", "tip_settling_time", "is_trajectory_npz", "is_trajectory_csv", "settling", "settling_text",
           "finite_max_abs", "SETTLING_FRACTION", "DEFAULT_DT", "DEFAULT_T"]

#: Control period of the node graph and of every sampled check, s (100 Hz).
DEFAULT_DT = 0.01
#: Simulated horizon of the paper's figures, s.
DEFAULT_T = 20.0
#: Tip settling band: fraction of |w_tip(0)|.
SETTLING_FRACTION = 0.05


def _check_dt(dt):
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) or not np.isfinite(dt) or dt <= 0:
        raise ParameterError("dt", dt, "control period must be a finite number > 0 (s)")
    return float(dt)


def zoh(A: np.ndarray, B: np.ndarray, dt: float):
    """Exact zero-order-hold discretisation.

    ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    dt : float
        Sample period, s.

    Returns
    -------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
    """
    dt = _check_dt(dt)
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def paper_initial_condition(spec: ModelSpec) -> np.ndarray:
    """Initial state of eq. (14): ``w(x_j, 0) = sin(3 pi x_j / (2 L))``, zero velocity.

    Returns
    -------
    ndarray, shape (2N,)
        [w (m); w_dot (m/s)].
    """
    x = node_positions(spec)
    w = np.sin(1.5 * np.pi * x / spec.params.L)
    return np.concatenate([w, np.zeros(spec.n)])


@dataclass
class Trajectory:
    """A sampled trajectory.

    Attributes
    ----------
    t : ndarray, shape (K+1,)
        Sample times, s.
    x : ndarray, shape (K+1, 2N)
        States [w (m); w_dot (m/s)] at t.
    u : ndarray, shape (K+1, N)
        Inputs (m/s^2) held from t_k; the last row repeats K x_K for completeness.
    spec : ModelSpec
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    spec: ModelSpec

    @property
    def w_tip(self) -> np.ndarray:
        return self.x[:, self.spec.n - 1]

    def settling_time(self) -> float:
        return tip_settling_time(self.t, self.w_tip)

    #: More arrays for the .npz (``plant``, ``status`` of ``python -m sim simulate``).
    extra = None

    def save_npz(self, path):
        atomic_file(path, lambda f: np.savez(f, t=self.t, x=self.x, u=self.u,
                                         model=np.array(self.spec.canonical()), **(self.extra or {})))

    def save_csv(self, path):
        n = self.spec.n
        header = (["t"] + [f"w_{j}" for j in range(1, n + 1)] + [f"v_{j}" for j in range(1, n + 1)]
                  + [f"u_{j}" for j in range(1, n + 1)])

        def write(f):
            s = io.StringIO()
            wr = csv.writer(s)
            wr.writerow(header)
            for k in range(len(self.t)):
                wr.writerow([repr(float(v)) for v in np.concatenate([[self.t[k]], self.x[k], self.u[k]])])
            f.write(s.getvalue().encode())
        atomic_file(path, write)


def _check_T(T):
    if isinstance(T, bool) or not isinstance(T, (int, float, np.floating)) or not np.isfinite(T) or T <= 0:
        raise ParameterError("T", T, "horizon must be a finite number > 0 (s)")
    return float(T)


def _prepare(spec, K, dt, T, x0):
    dt, T = _check_dt(dt), _check_T(T)
    n = spec.n
    if K is None:
        K = np.zeros((n, 2 * n))
    K = np.asarray(K, dtype=float)
    if K.shape != (n, 2 * n):
        raise ParameterError("K", K.shape, f"gain must have shape ({n}, {2 * n})")
    if not np.all(np.isfinite(K)):
        raise ParameterError("K", "non-finite entries", "gain must be finite")
    x = paper_initial_condition(spec) if x0 is None else np.asarray(x0, dtype=float).copy()
    if x.shape != (2 * n,):
        raise ParameterError("x0", x.shape, f"initial state must have shape ({2 * n},)")
    if not np.all(np.isfinite(x)):
        raise ParameterError("x0", "non-finite entries", "initial state must be finite")
    steps = int(round(T / dt))
    if steps < 1:
        raise ParameterError("T", T, f"horizon must be at least one control period dt={dt} s")
    return K, x, dt, steps


def simulate(spec: ModelSpec, K: np.ndarray | None = None, dt: float = DEFAULT_DT,
             T: float = DEFAULT_T, x0: np.ndarray | None = None) -> Trajectory:
    """Simulate the beam under the sampled state feedback ``u_k = K x_k`` (open loop if K is None).

    Parameters
    ----------
    spec : ModelSpec
    K : ndarray, shape (N, 2N), optional
        Gain, u in m/s^2 per (m, m/s).
    dt : float
        Control (sample) period, s.
    T : float
        Horizon, s; ``round(T/dt)`` steps are taken.
    x0 : ndarray, shape (2N,), optional
        Initial state; default eq. (14).

    Returns
    -------
    Trajectory
    """
    K, x, dt, steps = _prepare(spec, K, dt, T, x0)
    n = spec.n
    A, B, _, _ = state_space(spec)
    Ad, Bd = zoh(A, B, dt)
    Acl = Ad + Bd @ K
    X = np.empty((steps + 1, 2 * n))
    X[0] = x
    for k in range(steps):
        X[k + 1] = Acl @ X[k]
    U = X @ K.T
    t = dt * np.arange(steps + 1)
    return Trajectory(t=t, x=X, u=U, spec=spec)


def simulate_ivp(spec: ModelSpec, K: np.ndarray | None = None, dt: float = DEFAULT_DT,
                 T: float = DEFAULT_T, x0: np.ndarray | None = None, rtol: float = 1e-12,
                 atol: float = 1e-14, method: str = "DOP853") -> Trajectory:
    """The same sampled-data loop as :func:`simulate`, integrated by ``scipy.integrate.solve_ivp``.

    An independent check of the exact ZOH discretisation: each hold interval
    ``[t_k, t_k+1)`` is integrated from ``x_k`` with ``u_k = K x_k`` fixed (restarting
    the integrator at the input's jumps); open loop is one call with output at the
    sample times. Arguments as :func:`simulate`; ``rtol``, ``atol`` (m, m/s) and
    ``method`` go to solve_ivp.

    Returns
    -------
    Trajectory
    """
    import scipy.integrate  # scipy.integrate: the solve_ivp cross-check only (import sim.simulate stays fast)

    K, x, dt, steps = _prepare(spec, K, dt, T, x0)
    n = spec.n
    A, B, _, _ = state_space(spec)
    t = dt * np.arange(steps + 1)
    opts = dict(method=method, rtol=rtol, atol=atol)
    if method in ("Radau", "BDF", "LSODA"):
        opts["jac"] = A
    if not np.any(K):
        sol = scipy.integrate.solve_ivp(lambda _t, y: A @ y, (0.0, t[-1]), x, t_eval=t, **opts)
        if not sol.success:
            raise SolverError(f"solve_ivp failed: {sol.message}")
        X = sol.y.T.copy()
    else:
        X = np.empty((steps + 1, 2 * n))
        X[0] = x
        for k in range(steps):
            Bu = B @ (K @ X[k])
            sol = scipy.integrate.solve_ivp(lambda _t, y: A @ y + Bu, (t[k], t[k + 1]), X[k], **opts)
            if not sol.success:
                raise SolverError(f"solve_ivp failed on [{t[k]}, {t[k + 1]}]: {sol.message}")
            X[k + 1] = sol.y[:, -1]
    return Trajectory(t=t, x=X, u=X @ K.T, spec=spec)


def max_relative_difference(a: Trajectory, b: Trajectory) -> float:
    """``max_k |x_a(t_k) - x_b(t_k)|_inf / max_k |x_b(t_k)|_inf`` per half of the state.

    Displacements (m) and velocities (m/s) are compared separately, each relative
    to its own peak, and the larger ratio is returned (dimensionless).
    """
    if a.x.shape != b.x.shape or not np.allclose(a.t, b.t, rtol=0, atol=1e-12):
        raise ParameterError("trajectory", a.x.shape, f"does not match {b.x.shape} on the same times")
    n = a.spec.n
    out = 0.0
    for sl in (slice(0, n), slice(n, 2 * n)):
        scale = np.max(np.abs(b.x[:, sl]))
        if scale > 0:
            out = max(out, float(np.max(np.abs(a.x[:, sl] - b.x[:, sl])) / scale))
    return out


def tip_settling_time(t: np.ndarray, w_tip: np.ndarray, fraction: float = SETTLING_FRACTION) -> float:
    """The project's one definition of the tip settling time, s.

    The last time in [t_0, t_end] at which ``|w_tip(t)| >= fraction * |w_tip(t_0)|``
    (0.0 if that happens only at t_0; t_end if the tip never settles within the
    horizon, i.e. it is still outside the band at the last sample).

    Parameters
    ----------
    t : ndarray, shape (K,)
        Sample times, s.
    w_tip : ndarray, shape (K,)
        Tip displacement, m.
    fraction : float
        Band as a fraction of the initial tip displacement.
    """
    t = np.asarray(t, dtype=float)
    w = np.abs(np.asarray(w_tip, dtype=float))
    if t.shape != w.shape or t.ndim != 1 or t.size == 0:
        raise ParameterError("w_tip", w.shape, "must be 1-D and match t")
    band = fraction * w[0]
    outside = np.nonzero(w >= band)[0]
    return float(t[outside[-1]] - t[0]) if outside.size else 0.0


#: The three states of a settling figure.
SETTLING_STATES = ("settled", "not settled", "unstable")


def settling(t: np.ndarray, w_tip: np.ndarray, *, unstable: bool = False,
             fraction: float = SETTLING_FRACTION) -> dict:
    """The tip settling figure in its three states, as every report prints it.

    Returns
    -------
    dict
        ``settling_status``: ``"settled"`` (``tip_settling_s`` is the time of
        :func:`tip_settling_time`, s), ``"not settled"`` (the tip is outside the band at the
        horizon: ``tip_settling_s`` is None, ``horizon_s`` says within what) or ``"unstable"``
        (the loop is unstable or left its divergence bound: ``tip_settling_s`` is None).
    """
    t = np.asarray(t, dtype=float)
    w = np.asarray(w_tip, dtype=float)
    horizon = float(t[-1] - t[0]) if t.size else 0.0
    if unstable or not np.all(np.isfinite(w)):
        return {"settling_status": "unstable", "tip_settling_s": None, "horizon_s": horizon}
    ts = tip_settling_time(t, w, fraction)
    if abs(w[-1]) >= fraction * abs(w[0]) and w[0] != 0:
        return {"settling_status": "not settled", "tip_settling_s": None, "horizon_s": horizon}
    return {"settling_status": "settled", "tip_settling_s": ts, "horizon_s": horizon}


def settling_text(d: dict) -> str:
    """``"0.43 s"``, ``"not settled within 20 s"`` or ``"unstable"`` from a :func:`settling` dict."""
    st = d.get("settling_status")
    if st == "settled" and d.get("tip_settling_s") is not None:
        return f"{d['tip_settling_s']:.2f} s"
    if st == "not settled":
        return f"not settled within {d.get('horizon_s', float('nan')):g} s"
    return "unstable"


def finite_max_abs(a) -> float | None:
    """max |a|, or None when ``a`` holds a non-finite value (a diverging loop has no effort figure)."""
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        m = float(np.max(np.abs(a)))
    return m if math.isfinite(m) else None


def is_trajectory_npz(path) -> bool:
    """Whether ``path`` is a trajectory written by :meth:`Trajectory.save_npz` (t, x, u, model)."""
    with np.load(path, allow_pickle=False) as z:
        return {"t", "x", "u", "model"} <= set(z.files)


def is_trajectory_csv(path) -> bool:
    """Whether ``path`` is a trajectory CSV written by :meth:`Trajectory.save_csv` (header ``t,w_1,...``)."""
    with open(path, encoding="utf-8") as f:
        return f.readline().startswith("t,w_1,")
