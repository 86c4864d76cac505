"""synthesis.latency: the sampled loop with a uniform command latency, and the latency it holds."""

import numpy as np
import pytest

from common.errors import ParameterError
from sim.beam import state_space
from sim.params import ModelSpec
from sim.plant import LinearPlant
from sim.simulate import zoh
from synthesis.latency import latency_input_matrix, latency_loop, latency_radius, tolerated_latency

DT = 0.01


def _loop(n=6):
    spec = ModelSpec(n=n)
    A, B, _, _ = state_space(spec)
    Ad, Bd = zoh(A, B, DT)
    # A stabilising tridiagonal-ish gain: damping on the own velocity, a little on the neighbours'.
    K = np.zeros((n, 2 * n))
    K[np.arange(n), n + np.arange(n)] = -30.0
    K[np.arange(n - 1), n + np.arange(1, n)] = -5.0
    return spec, A, B, Ad, Bd, K


def _rho(M):
    return float(np.abs(np.linalg.eigvals(M)).max())


def test_no_latency_is_the_plain_loop_and_a_whole_period_is_the_one_step_delay():
    spec, A, B, Ad, Bd, K = _loop()
    assert _rho(Ad + Bd @ K) < 1.0
    assert latency_radius(A, B, K, DT, 0.0) == pytest.approx(_rho(Ad + Bd @ K), rel=1e-12)
    # tau = dt: x_k+1 = Ad x_k + Bd K x_k-1, written on the state [x_k; x_k-1].
    n2 = 2 * spec.n
    delay = np.block([[Ad, Bd @ K], [np.eye(n2), np.zeros((n2, n2))]])
    assert latency_radius(A, B, K, DT, DT) == pytest.approx(_rho(delay), rel=1e-9)
    assert np.array_equal(latency_input_matrix(A, B, DT, DT), Bd)


def test_the_latency_loop_is_the_plant_with_the_held_command_switching_at_tau():
    spec, A, B, Ad, Bd, K = _loop()
    tau = 0.0037
    M = latency_loop(Ad, Bd, latency_input_matrix(A, B, DT, tau), K)
    rng = np.random.default_rng(1)
    x, u_prev = rng.standard_normal(2 * spec.n), rng.standard_normal(spec.n)
    p = LinearPlant(spec, DT, x)
    p.u_held = u_prev
    p.step(K @ x, switch=np.full(spec.n, tau))                       # the cut method, exact
    z = M @ np.concatenate([x, u_prev])
    assert np.max(np.abs(z[:2 * spec.n] - p.x)) <= 1e-12 * np.max(np.abs(p.x))
    assert np.allclose(z[2 * spec.n:], K @ x, rtol=0, atol=1e-14)


def test_the_tolerated_latency_is_where_the_radius_crosses_one():
    spec, A, B, Ad, Bd, K = _loop()
    # A gain this strong is stable without latency and unstable with a whole period of it.
    r = tolerated_latency(A, B, 4.0 * K, DT, tol=1e-7)
    assert r["rho_0"] < 1.0 and r["rho_dt"] > 1.0 and not r["holds_period"]
    t = r["tau_max_s"]
    assert 0.0 < t < DT
    assert latency_radius(A, B, 4.0 * K, DT, t) < 1.0 <= latency_radius(A, B, 4.0 * K, DT, t + 2e-7)
    weak = tolerated_latency(A, B, 0.1 * K, DT)                     # a gentle gain holds the period
    assert weak["holds_period"] and weak["tau_max_s"] == DT and weak["rho_dt"] < 1.0
    with pytest.raises(ParameterError, match="tau"):
        latency_input_matrix(A, B, DT, 2 * DT)
