"""The simulator node's beam, ROS-free: one exact zero-order-hold step per resolved set of commands.

:class:`BeamStepper` holds the state x_k = [w; w_dot] (2N,) of the semi-discrete beam, applies

    x_{k+1} = Ad x_k + Bd u_k          (Ad, Bd from :func:`sim.simulate.zoh` at the control period)

with the commands u_k (N,) of step k, then the events queued during the step (``reset``: back to
x0, sim time goes on; ``kick``: add an amplitude to one segment's velocity), and records the run
on the sim-time grid (x, u, late and missing counts per period, wall times) for ``run.npz``.
"""

from __future__ import annotations

import math

import numpy as np

from common.errors import ParameterError

__all__ = ["BeamStepper", "EVENT_CODES"]

#: Event kind -> code in the ``events`` array of run.npz (rows: step, code, segment, amplitude).
EVENT_CODES = {"reset": 0, "kick": 1}


class BeamStepper:
    """State, events and recording of the simulated beam.

    Parameters
    ----------
    Ad : ndarray, shape (2N, 2N)
        Discrete state matrix of one control period.
    Bd : ndarray, shape (2N, N)
        Discrete input matrix (u in m/s^2).
    x0 : ndarray, shape (2N,)
        Initial state [w (m); w_dot (m/s)]; ``reset`` returns to it.
    kick_segment : int
        1-based segment whose velocity a ``kick`` changes.
    kick_amplitude : float
        Velocity a ``kick`` adds, m/s.
    w_max : float
        Divergence bound, m: :attr:`diverged_at` is set to the first step after which some
        ``|w_i|`` exceeds it (or is not finite). The stepper keeps stepping; its owner stops.
    """

    def __init__(self, Ad, Bd, x0, kick_segment: int, kick_amplitude: float, w_max: float = math.inf):
        self.Ad = np.asarray(Ad, dtype=float)
        self.Bd = np.asarray(Bd, dtype=float)
        self.n = n = self.Bd.shape[1]
        self.x0 = np.array(x0, dtype=float)
        if self.Ad.shape != (2 * n, 2 * n) or self.Bd.shape != (2 * n, n) or self.x0.shape != (2 * n,):
            raise ParameterError("x0", self.x0.shape, f"Ad, Bd and x0 must be (2N, 2N), (2N, N), (2N,) with N = {n}")
        if not 1 <= int(kick_segment) <= n:
            raise ParameterError("kick_segment", kick_segment, f"must be in [1, {n}]")
        self.kick_segment = int(kick_segment)
        self.kick_amplitude = float(kick_amplitude)
        if not (isinstance(w_max, (int, float)) and w_max > 0):
            raise ParameterError("w_max", w_max, "must be > 0 (m)")
        self.w_max = float(w_max)
        self.diverged_at = None
        self.x = self.x0.copy()
        self.k = 0
        self.pending = []            # event kinds queued for the end of the current step
        self.events = []             # (step, code, segment, amplitude) applied
        self.rec_x = [self.x.copy()]
        self.rec_u, self.rec_late, self.rec_missing, self.rec_res_wall = [], [], [], []

    def queue(self, kind: str) -> None:
        """Apply event ``kind`` (``reset`` or ``kick``) right after the current step."""
        if kind not in EVENT_CODES:
            raise ParameterError("event", kind, f"must be one of {', '.join(EVENT_CODES)}")
        self.pending.append(kind)

    def step(self, u, n_late: int = 0, n_missing: int = 0, wall: float = float("nan")) -> list:
        """Advance from step k to k+1 with commands ``u`` (N,), m/s^2; returns the events applied.

        ``n_late`` / ``n_missing`` (segments whose command was reused / zero) and the wall time
        ``wall`` (s) of the decision are recorded with the step.
        """
        u = np.asarray(u, dtype=float)
        self.rec_u.append(u)
        self.rec_late.append(int(n_late))
        self.rec_missing.append(int(n_missing))
        self.rec_res_wall.append(wall)
        self.x = self.Ad @ self.x + self.Bd @ u
        self.k += 1
        applied = self.pending
        self.pending = []
        for ev in applied:
            if ev == "reset":
                self.x = self.x0.copy()
                self.events.append((self.k, EVENT_CODES[ev], 0, 0.0))
            else:
                self.x[self.n + self.kick_segment - 1] += self.kick_amplitude
                self.events.append((self.k, EVENT_CODES[ev], self.kick_segment, self.kick_amplitude))
        self.rec_x.append(self.x.copy())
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
                    x0=self.x0)
