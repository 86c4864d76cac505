"""The offline loop a run is compared with, over the same steps, events and rows (and, for a
real-time run, the same command switch times)."""

from __future__ import annotations

import json

import numpy as np

from arm.degraded import ROW_CODES, gain_of_rows
from sim.beam import state_space
from sim.plant import LinearPlant, plant_from_record
from sim.stepper import EVENT_CODES

__all__ = ["offline_replay"]


def offline_replay(spec, K, dt, steps, x0, events, rows=None, fallback=None, plant=None, switch=None,
                   applied=None, states=None):
    """The offline discrete closed loop over the same steps and events as a run.

    With ``switch`` (a real-time run: each command acted from its arrival) the replay is the
    run's own plant driven by what the run applied: step k from the run's state x_k with the
    run's command u_k, the previous applied command u_{k-1} held until ``switch[k]`` (the
    linear beam: one step from each recorded state; the rod: in sequence from its initial
    state), events as the simulator applies them. Without it, the zero-latency closed loop.

    Parameters
    ----------
    spec : ModelSpec
    K : ndarray, shape (N, 2N)
        Nominal gain.
    dt : float
        Control period, s.
    steps : int
    x0 : ndarray, shape (2N,)
    events : ndarray, shape (E, 4)
        Rows (step, code, segment, amplitude), codes of ``sim.stepper.EVENT_CODES``: reset to
        ``x0``, or a velocity kick of ``amplitude`` on ``segment``, applied after that step.
    rows : ndarray, shape (steps, N), optional
        The row each segment's command of each step was computed with (``run.npz`` ``rows``,
        ``arm.degraded.ROW_CODES``). Where every row is nominal the loop is
        ``sim.simulate.simulate``'s; otherwise each step runs with the gain of its rows
        (``arm.degraded.gain_of_rows``: fallback rows, dropped terms, zero for a missing command).
    fallback : dict, optional
        The fallback matrices the segments applied (None: they dropped the lost terms).
    plant : str or dict, optional
        The run's ``run.npz`` ``plant`` record: a Cosserat rod run is replayed on the same rod
        (``sim.plant.plant_from_record``), step by step with the gain of each step's rows, so the
        deviation compares the graph with its own plant; None or linear: the linear beam.
    switch : ndarray, shape (steps, N), optional
        ``run.npz`` ``switch``, s: with ``applied`` (``u``, (steps, N)) and ``states`` (``x``,
        (steps+1, 2N)), the replay of the run's plant described above.

    Returns
    -------
    ndarray, shape (steps+1, 2N)
    """
    n = spec.n
    x0 = np.asarray(x0, dtype=float)
    if switch is not None:
        return _with_switch(spec, dt, steps, x0, events, plant, np.asarray(switch, dtype=float)[:steps],
                            np.asarray(applied, dtype=float)[:steps], np.asarray(states, dtype=float))
    if plant is not None:
        rec = json.loads(str(plant)) if not isinstance(plant, dict) else plant
        if rec.get("kind") == "cosserat":
            return _on_plant(spec, K, dt, steps, events, rows, fallback, rec)
    if rows is not None and np.any(np.asarray(rows)[:steps] != ROW_CODES["nominal"]):
        return _switched(spec, K, dt, steps, x0, events, np.asarray(rows)[:steps], fallback)
    from sim.simulate import simulate  # scipy: loaded only where used
    X = np.empty((steps + 1, 2 * n))
    X[0] = x0
    bounds = sorted({int(e[0]) for e in events if 0 < int(e[0]) <= steps})
    start = 0
    xs = x0
    for b in bounds + [steps]:
        if b > start:
            tr = simulate(spec, K, dt=dt, T=(b - start) * dt, x0=xs)
            X[start:b + 1] = tr.x[: b - start + 1]
        if b == steps:
            break
        X[b] = xs = _apply_events(X[b].copy(), events, b, x0, n)
        start = b
    return X


def _apply_events(x, events, k, x0, n):
    for e in events:
        if int(e[0]) == k:
            if int(e[1]) == EVENT_CODES["reset"]:
                x = x0.copy()
            else:
                x[n + int(e[2]) - 1] += float(e[3])
    return x


def _switched(spec, K, dt, steps, x0, events, rows, fallback):
    """Step by step with the gain of each step's rows (the same ZOH as the simulator node)."""
    from sim.simulate import zoh  # scipy: loaded only where used
    n = spec.n
    A, B, _, _ = state_space(spec)
    Ad, Bd = zoh(A, B, dt)
    ev_steps = {int(e[0]) for e in events}
    cache = {}
    X = np.empty((steps + 1, 2 * n))
    X[0] = x0
    for k in range(steps):
        key = rows[k].tobytes()
        Acl = cache.get(key)
        if Acl is None:
            Acl = cache[key] = Ad + Bd @ gain_of_rows(K, rows[k], fallback)
        X[k + 1] = Acl @ X[k]
        if k + 1 in ev_steps:
            X[k + 1] = _apply_events(X[k + 1].copy(), events, k + 1, x0, n)
    return X


def _on_plant(spec, K, dt, steps, events, rows, fallback, record):
    """The closed loop on the run's own (nonlinear) plant, events applied as the simulator does."""
    n = spec.n
    p = plant_from_record(record, spec, dt)
    rows = None if rows is None else np.asarray(rows)[:steps]
    cache = {}
    X = np.empty((steps + 1, 2 * n))
    X[0] = p.x
    for k in range(steps):
        if rows is None:
            G = K
        else:
            key = rows[k].tobytes()
            G = cache.get(key)
            if G is None:
                G = cache[key] = gain_of_rows(K, rows[k], fallback)
        p.step(G @ X[k])
        _plant_events(p, events, k + 1)
        X[k + 1] = p.x
    return X


def _plant_events(p, events, k):
    """The run's events after step k, applied to plant ``p`` (reset, or a kick)."""
    for e in events:
        if int(e[0]) == k:
            if int(e[1]) == EVENT_CODES["reset"]:
                p.reset()
            else:
                p.kick(int(e[2]), float(e[3]))


def _with_switch(spec, dt, steps, x0, events, record, switch, applied, states):
    """The run's plant under the run's applied commands and switch times (see offline_replay)."""
    n = spec.n
    rec = {} if record is None else (json.loads(str(record)) if not isinstance(record, dict) else record)
    rod = rec.get("kind") == "cosserat"
    p = plant_from_record(rec, spec, dt) if rod else LinearPlant(spec, dt, x0)
    if not rod:
        h = rec.get("actuator_period_s")
        if h is not None:
            p.prepare_switch_grid(float(h))
    X = np.empty((steps + 1, 2 * n))
    X[0] = p.x if rod else x0
    held = np.zeros(n)
    for k in range(steps):
        if not rod:
            p.x, p.u_held = states[k].copy(), held      # one step from the run's state
        p.step(applied[k], switch=switch[k])
        held = applied[k]
        _plant_events(p, events, k + 1)
        X[k + 1] = p.x
    return X
