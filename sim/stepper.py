"""The simulator's beam, ROS-free: the plant protocol and one step per resolved set of commands.

The **plant protocol** (docs/MODEL.md "Plants") is what every simulated arm offers, the
linear exact-ZOH beam (:class:`MatrixPlant` here, :class:`sim.plant.LinearPlant` with switch
times) and the Cosserat rod (:class:`sim.rod.CosseratPlant`) alike:

* ``n`` (segments), ``dt`` (control period, s), ``x0`` (2N,), ``x`` (2N,): the state
  [w (m); w_dot (m/s)] at the N segment points s_i = i L / N, lab frame;
* ``step(u, switch=None)``: advance one control period with the commands u (N,), m/s^2, held;
  ``switch`` (N,), s in [0, dt]: segment i's previous command is held until ``switch[i]`` into
  the period and ``u[i]`` from then on (None or all zero: u over the whole period);
* ``reset()``: back to the initial state (the rod: positions, velocities, directors, omega);
* ``kick(segment, amplitude)``: add ``amplitude`` m/s to the transverse velocity of the 1-based
  segment (the rod: over that segment's share of the rod);
* ``record()``: the JSON-able description written as ``run.npz`` ``plant``.

:class:`BeamStepper` owns a plant: it applies the commands u_k (N,) of step k, then the events
queued during the step (``reset``: back to x0, sim time goes on; ``kick``), checks the divergence
bound, and records the run on the sim-time grid (x, u, late and missing counts per period, wall
times) for ``run.npz``. numpy only (the simulator's protocol in ``arm/`` imports it).
"""

from __future__ import annotations

import json
import math

import numpy as np

from common.errors import ParameterError

__all__ = ["BeamStepper", "MatrixPlant", "EVENT_CODES", "check_switch"]

#: Event kind -> code in the ``events`` array of run.npz (rows: step, code, segment, amplitude).
EVENT_CODES = {"reset": 0, "kick": 1}


def check_switch(switch, n: int, dt: float):
    """The validated switch times (N,) in [0, dt] s, or None when there are none (or all are 0)."""
    if switch is None:
        return None
    s = np.asarray(switch, dtype=float)
    # Two reductions (a nan fails both comparisons): this runs at every real-time step.
    hi = s.max() if s.shape == (n,) else math.nan
    if not (hi <= dt and s.min() >= 0.0):
        raise ParameterError("switch", s.shape if s.shape != (n,) else s.tolist(),
                             f"switch times must be N={n} values in [0, dt={dt:g}] s")
    return s if hi > 0 else None


class MatrixPlant:
    """The linear beam as given ZOH matrices: x_{k+1} = Ad x_k + Bd u_k (numpy only).

    Parameters
    ----------
    Ad : ndarray, shape (2N, 2N)
        Discrete state matrix of one control period.
    Bd : ndarray, shape (2N, N)
        Discrete input matrix (u in m/s^2).
    x0 : ndarray, shape (2N,)
        Initial state [w (m); w_dot (m/s)].
    dt : float
        The control period the matrices belong to, s (only recorded; switch times need
        :class:`sim.plant.LinearPlant`, which can discretise sub-intervals).
    """

    kind = "linear"

    def __init__(self, Ad, Bd, x0, dt: float = float("nan")):
        self.Ad = np.asarray(Ad, dtype=float)
        self.Bd = np.asarray(Bd, dtype=float)
        self.n = n = self.Bd.shape[1]
        self.x0 = np.array(x0, dtype=float)
        if self.Ad.shape != (2 * n, 2 * n) or self.Bd.shape != (2 * n, n) or self.x0.shape != (2 * n,):
            raise ParameterError("x0", self.x0.shape, f"Ad, Bd and x0 must be (2N, 2N), (2N, N), (2N,) with N = {n}")
        self.dt = float(dt)
        self.x = self.x0.copy()
        self.u_held = np.zeros(n)

    def step(self, u, switch=None):
        if check_switch(switch, self.n, self.dt if math.isfinite(self.dt) else math.inf) is not None:
            raise ParameterError("switch", "given", "this plant has one ZOH matrix pair only: use "
                                 "sim.plant.LinearPlant for switch times within the period")
        self.x = self.Ad @ self.x + self.Bd @ u
        self.u_held = np.asarray(u, dtype=float)
        return self.x

    def reset(self):
        self.x = self.x0.copy()

    def kick(self, segment: int, amplitude: float):
        self.x[self.n + segment - 1] += amplitude

    def record(self) -> dict:
        return {"kind": "linear", "discretisation": "exact ZOH (given matrices)"}


class BeamStepper:
    """State, events and recording of the simulated beam.

    Parameters
    ----------
    plant : plant (the protocol above), or ndarray Ad, shape (2N, 2N)
        The simulated arm; or, as before the protocol, the ZOH matrices ``Ad, Bd`` and ``x0``
        (a :class:`MatrixPlant`).
    Bd, x0 : ndarray, optional
        With ``plant`` = Ad: the discrete input matrix (2N, N) and the initial state (2N,).
    kick_segment : int
        1-based segment whose velocity a ``kick`` changes.
    kick_amplitude : float
        Velocity a ``kick`` adds, m/s.
    w_max : float
        Divergence bound, m: :attr:`diverged_at` is set to the first step after which some
        ``|w_i|`` exceeds it (or is not finite). The stepper keeps stepping; its owner stops.
    """

    def __init__(self, plant, Bd=None, x0=None, kick_segment: int = 0, kick_amplitude: float = 0.0,
                 w_max: float = math.inf):
        if not hasattr(plant, "step"):
            plant = MatrixPlant(plant, Bd, x0)
        self.plant = plant
        self.n = n = plant.n
        self.x0 = np.array(plant.x0, dtype=float)
        if not 1 <= int(kick_segment) <= n:
            raise ParameterError("kick_segment", kick_segment, f"must be in [1, {n}]")
        self.kick_segment = int(kick_segment)
        self.kick_amplitude = float(kick_amplitude)
        if not (isinstance(w_max, (int, float)) and w_max > 0):
            raise ParameterError("w_max", w_max, "must be > 0 (m)")
        self.w_max = float(w_max)
        self.diverged_at = None
        self.k = 0
        self.pending = []            # event kinds queued for the end of the current step
        self.events = []             # (step, code, segment, amplitude) applied
        self.rec_x = [np.array(self.x, dtype=float)]
        self.rec_u, self.rec_late, self.rec_missing, self.rec_res_wall = [], [], [], []

    def queue(self, kind: str) -> None:
        """Apply event ``kind`` (``reset`` or ``kick``) right after the current step."""
        if kind not in EVENT_CODES:
            raise ParameterError("event", kind, f"must be one of {', '.join(EVENT_CODES)}")
        self.pending.append(kind)

    @property
    def x(self):
        """The plant's current state [w (m); w_dot (m/s)], shape (2N,)."""
        return self.plant.x

    @property
    def Ad(self):
        """The linear plant's discrete state matrix (a plant given as matrices)."""
        return self.plant.Ad

    @property
    def Bd(self):
        return self.plant.Bd

    def step(self, u, n_late: int = 0, n_missing: int = 0, wall: float = float("nan"), switch=None) -> list:
        """Advance from step k to k+1 with commands ``u`` (N,), m/s^2; returns the events applied.

        ``n_late`` / ``n_missing`` (segments whose command was reused / zero) and the wall time
        ``wall`` (s) of the decision are recorded with the step; ``switch`` (N,) s, optional:
        per-segment times within the period at which ``u`` takes over from the previous command
        (the plant protocol's ``step``).
        """
        u = np.asarray(u, dtype=float)
        self.rec_u.append(u)
        self.rec_late.append(int(n_late))
        self.rec_missing.append(int(n_missing))
        self.rec_res_wall.append(wall)
        if switch is None:
            self.plant.step(u)
        else:
            self.plant.step(u, switch=switch)
        self.k += 1
        applied = self.pending
        self.pending = []
        for ev in applied:
            if ev == "reset":
                self.plant.reset()
                self.events.append((self.k, EVENT_CODES[ev], 0, 0.0))
            else:
                self.plant.kick(self.kick_segment, self.kick_amplitude)
                self.events.append((self.k, EVENT_CODES[ev], self.kick_segment, self.kick_amplitude))
        self.rec_x.append(np.array(self.x, dtype=float))
        if self.diverged_at is None and not np.all(np.abs(self.x[:self.n]) <= self.w_max):
            self.diverged_at = self.k
        return applied

    def max_abs_w(self) -> float:
        """Largest |w_i| of the current state, m (nan propagates)."""
        return float(np.max(np.abs(self.x[:self.n])))

    @property
    def steps(self) -> int:
        """Number of steps taken."""
        return len(self.rec_u)

    def late_periods(self) -> int:
        """Periods in which at least one command was not in at the decision (reused or zero)."""
        return int(np.count_nonzero(np.add(self.rec_late, self.rec_missing))) if self.rec_u else 0

    def missing_periods(self) -> int:
        """Periods in which at least one segment got zero."""
        return int(np.count_nonzero(self.rec_missing)) if self.rec_u else 0

    def arrays(self, dt: float) -> dict:
        """The recording as arrays: t (K+1,) s, x (K+1, 2N), u (K, N), late, missing, res_wall (K,), events, x0."""
        K, n = self.steps, self.n
        X = np.array(self.rec_x[:K + 1])
        return dict(t=np.arange(X.shape[0]) * dt, x=X, u=np.array(self.rec_u).reshape(K, n),
                    late=np.array(self.rec_late, dtype=int), missing=np.array(self.rec_missing, dtype=int),
                    res_wall=np.array(self.rec_res_wall), events=np.array(self.events, dtype=float).reshape(-1, 4),
                    x0=self.x0, plant=np.array(json.dumps(self.plant.record(), sort_keys=True)))
