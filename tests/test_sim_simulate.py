"""Exact ZOH simulation (sim.simulate): discretisation, solve_ivp cross-check, settling time, files."""

import csv

import numpy as np
import pytest
import scipy.linalg

from sim.beam import state_space
from common.errors import ParameterError
from sim.params import ModelSpec
from sim.simulate import (DEFAULT_DT, Trajectory, max_relative_difference, paper_initial_condition, simulate,
                          simulate_ivp, tip_settling_time, zoh)


def velocity_feedback(n, kp=0.5, kd=1.0, kn=0.2):
    """A tridiagonal (set S) gain: u = -kp w - kd v + kn (v_j-1 + v_j+1)."""
    eye = np.eye(n)
    return np.hstack([-kp * eye, -(kd * eye - kn * (np.eye(n, k=1) + np.eye(n, k=-1)))])


def test_zoh_against_its_integral_definition():
    spec = ModelSpec(n=8, bc="clamped", damping=0.01)
    A, B, _, _ = state_space(spec)
    dt = 0.05
    Ad, Bd = zoh(A, B, dt)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * dt), rtol=1e-13, atol=1e-15)
    # Bd = A^{-1} (Ad - I) B (A invertible: the stiffness is positive definite)
    np.testing.assert_allclose(Bd, np.linalg.solve(A, (Ad - np.eye(16)) @ B), rtol=1e-9, atol=1e-13)
    with pytest.raises(ParameterError, match="^dt="):
        zoh(A, B, 0.0)


def test_paper_initial_condition():
    spec = ModelSpec(n=40)
    x0 = paper_initial_condition(spec)
    j = np.arange(1, 41)
    np.testing.assert_allclose(x0[:40], np.sin(1.5 * np.pi * j / 40))
    assert not x0[40:].any() and x0[39] == pytest.approx(-1.0)


@pytest.mark.parametrize("bc", ["paper", "clamped"])
def test_zoh_agrees_with_solve_ivp(bc):
    """1e-8 relative over 20 s (open loop) and 5 s (closed loop) at N = 10.

    N = 10 keeps the top mode (4 b / h^2 = 10.7 rad/s) resolvable by DOP853 at rtol 1e-12 (the
    global error then stays ~1e-11); a loose rtol = 1e-5 shows the check can fail.
    """
    spec = ModelSpec(n=10, bc=bc)
    a, b = simulate(spec, T=20.0), simulate_ivp(spec, T=20.0)
    assert max_relative_difference(b, a) < 1e-8
    K = velocity_feedback(10)
    a, b = simulate(spec, K, T=5.0), simulate_ivp(spec, K, T=5.0)
    assert max_relative_difference(b, a) < 1e-8
    assert np.max(np.abs(a.x[-1])) < 0.5 * np.max(np.abs(a.x[0]))   # the feedback acts
    np.testing.assert_allclose(a.u, a.x @ K.T)
    loose = simulate_ivp(spec, T=20.0, rtol=1e-5, atol=1e-8)
    assert max_relative_difference(loose, simulate(spec, T=20.0)) > 1e-8


def test_closed_loop_matches_manual_recursion():
    spec = ModelSpec(n=6, bc="clamped")
    K = velocity_feedback(6)
    A, B, _, _ = state_space(spec)
    Ad, Bd = zoh(A, B, 0.02)
    tr = simulate(spec, K, dt=0.02, T=1.0)
    x = paper_initial_condition(spec)
    for k in range(50):
        x = Ad @ x + Bd @ (K @ x)
    np.testing.assert_allclose(tr.x[-1], x, rtol=1e-12, atol=1e-14)
    assert tr.t.shape == (51,) and tr.t[-1] == pytest.approx(1.0)


def test_tip_settling_time_definition():
    t = np.linspace(0, 10, 1001)
    w = np.exp(-t)                         # |w| >= 0.05 until t = ln 20 = 2.996
    assert tip_settling_time(t, w) == pytest.approx(2.99, abs=0.011)
    assert tip_settling_time(t, -w) == tip_settling_time(t, w)
    w2 = w.copy()
    w2[700] = 0.06                         # a late excursion defines the settling time
    assert tip_settling_time(t, w2) == pytest.approx(7.0)
    assert tip_settling_time(t, np.ones_like(t)) == pytest.approx(10.0)   # never settles: T
    w3 = np.zeros_like(t)
    w3[0] = 1.0
    assert tip_settling_time(t, w3) == 0.0
    assert tip_settling_time(t + 5, w) == pytest.approx(2.99, abs=0.011)  # relative to t_0
    with pytest.raises(ParameterError):
        tip_settling_time(t, w[:-1])


def test_open_loop_undamped_never_settles():
    tr = simulate(ModelSpec(n=10))
    assert tr.settling_time() == pytest.approx(20.0)
    assert tr.x.shape == (2001, 20) and DEFAULT_DT == 0.01


@pytest.mark.parametrize("kw,field", [({"dt": 0.0}, "dt"), ({"dt": -1.0}, "dt"), ({"T": -2.0}, "T"),
                                      ({"T": float("nan")}, "T"), ({"T": 0.001}, "T"),
                                      ({"K": np.zeros((5, 5))}, "K"), ({"K": np.full((5, 10), np.nan)}, "K"),
                                      ({"x0": np.zeros(5)}, "x0"), ({"x0": np.full(10, np.inf)}, "x0")])
def test_bad_simulation_inputs_name_the_field(kw, field):
    spec = ModelSpec(n=5)
    for fn in (simulate, simulate_ivp):
        with pytest.raises(ParameterError) as ei:
            fn(spec, **kw)
        assert ei.value.field == field


def test_trajectory_files_roundtrip(tmp_path):
    spec = ModelSpec(n=5, bc="clamped")
    tr = simulate(spec, velocity_feedback(5), dt=0.1, T=1.0)
    tr.save_npz(tmp_path / "a.npz")
    tr.save_csv(tmp_path / "a.csv")
    with np.load(tmp_path / "a.npz") as z:
        np.testing.assert_array_equal(z["x"], tr.x)
        np.testing.assert_array_equal(z["u"], tr.u)
        assert str(z["model"]) == spec.canonical()
    rows = list(csv.reader(open(tmp_path / "a.csv")))
    assert rows[0][:2] == ["t", "w_1"] and rows[0][-1] == "u_5" and len(rows) == 12
    np.testing.assert_array_equal(np.array(rows[1:], dtype=float)[:, 1:11], tr.x)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "a.npz"]   # no temp files left
    assert isinstance(tr, Trajectory)
