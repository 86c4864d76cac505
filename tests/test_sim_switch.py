"""The linear plant's switch times: the precomputed table against the exact cut method."""

import numpy as np
import pytest

from common.errors import ParameterError
from sim.params import ModelSpec
from sim.plant import LinearPlant
from sim.simulate import zoh

DT = 0.01
H = 1e-4


def _pair(n, bc, seed=0):
    """Two plants of the same beam in the same random state: one with the table, one without."""
    rng = np.random.default_rng(seed)
    spec = ModelSpec(n=n, bc=bc)
    x0 = rng.standard_normal(2 * n)
    table, cut = LinearPlant(spec, DT, x0), LinearPlant(spec, DT, x0)
    table.prepare_switch_grid(H)
    u_held = rng.standard_normal(n)
    table.u_held, cut.u_held = u_held.copy(), u_held.copy()
    return rng, table, cut


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("n", [6, 20])
@pytest.mark.parametrize("bc", ["clamped", "paper"])
def test_the_table_and_the_cut_method_agree_on_random_grid_offsets(n, bc):
    rng, table, cut = _pair(n, bc, seed=n)
    for _ in range(20):
        s = rng.integers(0, int(round(DT / H)) + 1, size=n) * H
        s = np.minimum(s, DT)
        u = rng.standard_normal(n)
        assert table._grid_index(s) is not None                  # the table path is taken
        xt = table.step(u, switch=s).copy()
        xc = cut._cut(u, s)
        cut.x, cut.u_held = xc, u
        assert _rel(xt, xc) <= 1e-12
        assert np.array_equal(table.u_held, u)


@pytest.mark.parametrize("bc", ["clamped", "paper"])
def test_the_analytic_limits_all_new_and_all_held(bc):
    rng, table, _ = _pair(8, bc)
    x, held = table.x.copy(), table.u_held.copy()
    u = rng.standard_normal(8)
    # All switches at 0: u over the whole period (the plain step, bit for bit).
    assert np.array_equal(table.step(u, switch=np.zeros(8)), table.Ad @ x + table.Bd @ u)
    # All at dt: the held command over the whole period, u has no effect in it.
    table.x, table.u_held = x.copy(), held.copy()
    xt = table.step(u, switch=np.full(8, DT))
    assert _rel(xt, table.Ad @ x + table.Bd @ held) <= 1e-13
    assert np.array_equal(table.u_held, u)                       # the held value of the next period
    # The table entries themselves: G(0) = 0, G(dt) = Bd.
    assert np.all(table._grid_G[0] == 0) and np.array_equal(table._grid_G[-1], table.Bd.T)


def test_one_segment_switching_at_s_is_two_exact_zoh_pieces():
    n, i, s = 6, 2, 37 * H
    rng, table, _ = _pair(n, "clamped", seed=3)
    x, held = table.x.copy(), table.u_held.copy()
    u = rng.standard_normal(n)
    sw = np.zeros(n)
    sw[i] = s
    xt = table.step(u, switch=sw)
    # By hand: [0, s) with segment i still on its held command, then [s, dt) with u.
    first = u.copy()
    first[i] = held[i]
    A1, B1 = zoh(table.A, table.B, s)
    A2, B2 = zoh(table.A, table.B, DT - s)
    ref = A2 @ (A1 @ x + B1 @ first) + B2 @ u
    assert _rel(xt, ref) <= 1e-12
    # An off-grid time takes the cut method and agrees with the same hand computation.
    table.x, table.u_held = x.copy(), held.copy()
    sw[i] = s + 0.3 * H
    assert table._grid_index(sw) is None
    A1, B1 = zoh(table.A, table.B, sw[i])
    A2, B2 = zoh(table.A, table.B, DT - sw[i])
    assert _rel(table.step(u, switch=sw), A2 @ (A1 @ x + B1 @ first) + B2 @ u) <= 1e-12


def test_a_period_that_is_not_a_multiple_of_h_keeps_dt_in_the_table():
    spec = ModelSpec(n=4)
    p = LinearPlant(spec, 1 / 30, np.ones(8))
    p.prepare_switch_grid(1e-3)                                  # 33 offsets, then dt = 33.33 ms
    assert len(p._grid_s) == 35 and p._grid_s[-1] == 1 / 30
    assert p._grid_index(np.array([0.0, 1e-3, 0.033, 1 / 30])).tolist() == [0, 1, 33, 34]


@pytest.mark.parametrize("h", [0.0, -1e-4, float("nan"), float("inf"), 0.02, 1e-9, "x"])
def test_a_bad_actuator_period_is_refused_with_one_line(h):
    p = LinearPlant(ModelSpec(n=4), DT, np.zeros(8))
    with pytest.raises(ParameterError, match="actuator_period_s") as e:
        p.prepare_switch_grid(h)
    assert "\n" not in str(e.value) and "actuator_period_s" in str(e.value)


def test_the_replay_of_a_run_with_switch_times_is_exact_and_the_zero_latency_loop_differs():
    """A real-time-like run (commands u = K x_k acting from random grid offsets, a kick on the way)
    replayed by spawner.replay: the run's plant under its applied commands and switch times."""
    import json
    from spawner.replay import offline_replay
    n, steps = 6, 60
    spec = ModelSpec(n=n)
    rng = np.random.default_rng(7)
    x0 = np.concatenate([np.linspace(0.1, 1.0, n), np.zeros(n)])
    p = LinearPlant(spec, DT, x0)
    p.prepare_switch_grid(H)
    K = -0.5 * rng.random((n, 2 * n))
    X, U, S = [p.x.copy()], [], []
    events = np.array([[20, 1, n, 0.1]])
    for k in range(steps):
        u, s = K @ X[-1], rng.integers(1, 101, size=n) * H
        s = np.minimum(s, DT)
        p.step(u, switch=s)
        if k + 1 == 20:
            p.kick(n, 0.1)
        X.append(p.x.copy())
        U.append(u)
        S.append(s)
    X, U, S = np.array(X), np.array(U), np.array(S)
    rec = json.dumps(p.record())
    assert json.loads(rec)["actuator_period_s"] == H
    X_off = offline_replay(spec, K, DT, steps, x0, events, plant=rec, switch=S, applied=U, states=X)
    assert np.max(np.abs(X_off - X)) / np.max(np.abs(X)) <= 1e-13
    X_ideal = offline_replay(spec, K, DT, steps, x0, events, plant=rec)
    assert np.max(np.abs(X_ideal - X)) / np.max(np.abs(X)) > 1e-6


def test_a_rod_run_with_switch_times_is_replayed_on_the_same_rod():
    """The Cosserat rod cuts its period at the switch times; the replay of such a run (in sequence
    on the rod of the run's record) is the run, and the switch times change the rod's motion."""
    import json
    from sim.plant import make_plant
    from spawner.replay import offline_replay
    n, steps = 4, 6
    spec = ModelSpec(n=n)
    rod = make_plant("cosserat", spec, DT, initial_condition="tip-load", amplitude=0.01)
    plain = make_plant("cosserat", spec, DT, initial_condition="tip-load", amplitude=0.01)
    rng = np.random.default_rng(5)
    U = rng.uniform(-0.5, 0.5, size=(steps, n))
    S = np.minimum(rng.integers(1, 101, size=(steps, n)) * H, DT)
    X = [rod.x.copy()]
    for k in range(steps):
        rod.step(U[k], switch=S[k])
        plain.step(U[k])
        X.append(rod.x.copy())
    X = np.array(X)
    rec = json.dumps(rod.record())
    X_off = offline_replay(spec, np.zeros((n, 2 * n)), DT, steps, X[0], np.zeros((0, 4)), plant=rec, switch=S,
                           applied=U, states=X)
    assert np.array_equal(X_off, X)
    assert not np.allclose(plain.x, X[-1], rtol=0, atol=1e-12)
