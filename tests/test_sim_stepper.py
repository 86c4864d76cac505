"""sim.stepper.BeamStepper: the simulator node's ZOH step, events and recording, without ROS."""

import numpy as np
import pytest

from sim.beam import state_space
from common.errors import ParameterError
from sim.params import ModelSpec
from sim.simulate import paper_initial_condition, simulate, zoh
from sim.stepper import BeamStepper


def _stepper(n=6, dt=0.01):
    spec = ModelSpec(n=n)
    A, B, _, _ = state_space(spec)
    return spec, BeamStepper(*zoh(A, B, dt), paper_initial_condition(spec), n, 0.1)


def test_feedback_steps_reproduce_the_offline_discrete_closed_loop():
    # Two methods: stepping u_k = K x_k one step at a time must equal sim.simulate's closed loop.
    n, dt, T = 6, 0.01, 0.5
    spec, b = _stepper(n, dt)
    K = np.hstack([-10.0 * np.eye(n), -10.0 * np.eye(n)])
    for _ in range(int(round(T / dt))):
        b.step(K @ b.x)
    ref = simulate(spec, K, dt=dt, T=T)
    X = b.arrays(dt)["x"]
    assert X.shape == ref.x.shape
    assert np.max(np.abs(X - ref.x)) <= 1e-12 * np.max(np.abs(ref.x))


def test_reset_and_kick_apply_after_the_step_and_are_recorded():
    n = 4
    _, b = _stepper(n)
    b.step(np.zeros(n))
    b.queue("kick")
    x_before = b.Ad @ b.x
    assert b.step(np.zeros(n)) == ["kick"]
    assert b.x[n + n - 1] == pytest.approx(x_before[n + n - 1] + 0.1, abs=1e-15)
    b.queue("reset")
    b.step(np.ones(n))
    np.testing.assert_array_equal(b.x, b.x0)
    a = b.arrays(0.01)
    np.testing.assert_array_equal(a["events"], [[2, 1, n, 0.1], [3, 0, 0, 0.0]])
    assert a["u"].shape == (3, n) and a["x"].shape == (4, 2 * n) and a["t"][-1] == pytest.approx(0.03)
    with pytest.raises(ParameterError):
        b.queue("explode")


def test_late_and_missing_periods_are_counted_per_period():
    n = 4
    _, b = _stepper(n)
    b.step(np.zeros(n), n_late=2)
    b.step(np.zeros(n))
    b.step(np.zeros(n), n_missing=1)
    assert (b.steps, b.late_periods(), b.missing_periods()) == (3, 2, 1)


def test_bad_shapes_and_kick_segment_are_refused():
    spec = ModelSpec(n=4)
    A, B, _, _ = state_space(spec)
    Ad, Bd = zoh(A, B, 0.01)
    with pytest.raises(ParameterError):
        BeamStepper(Ad, Bd, np.zeros(7), 4, 0.1)
    with pytest.raises(ParameterError):
        BeamStepper(Ad, Bd, np.zeros(8), 5, 0.1)
