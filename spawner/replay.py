"""The offline discrete closed loop a run is compared with, over the same steps and events."""

from __future__ import annotations

import numpy as np

from sim.stepper import EVENT_CODES

__all__ = ["offline_replay"]


def offline_replay(spec, K, dt, steps, x0, events):
    """The offline discrete closed loop (``sim.simulate.simulate``) over the same steps and events.

    ``events`` rows (step, code, segment, amplitude), codes of ``sim.stepper.EVENT_CODES``: reset
    to ``x0``, or a velocity kick of ``amplitude`` on ``segment``.
    Returns X, shape (steps+1, 2N).
    """
    from sim.simulate import simulate
    n = spec.n
    X = np.empty((steps + 1, 2 * n))
    X[0] = x0
    bounds = sorted({int(e[0]) for e in events if 0 < int(e[0]) <= steps})
    start = 0
    xs = np.asarray(x0, dtype=float)
    for b in bounds + [steps]:
        if b > start:
            tr = simulate(spec, K, dt=dt, T=(b - start) * dt, x0=xs)
            X[start:b + 1] = tr.x[: b - start + 1]
        if b == steps:
            break
        xs = X[b].copy()
        for e in events:
            if int(e[0]) == b:
                if int(e[1]) == EVENT_CODES["reset"]:
                    xs = np.asarray(x0, dtype=float).copy()
                else:
                    xs[n + int(e[2]) - 1] += float(e[3])
        X[b] = xs
        start = b
    return X
