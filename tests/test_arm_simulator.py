"""arm.simulator_core.SimulatorCore: the simulator's protocol without ROS (handshake, commands, timeouts,
revival, events, divergence, the end of the run)."""

import numpy as np
import pytest

from arm.messages import READY_FRAME
from arm.simulator_core import SimulatorCore
from sim.beam import state_space
from common.errors import ParameterError
from sim.params import ModelSpec
from sim.plant import LinearPlant
from sim.simulate import paper_initial_condition, simulate, zoh

DT = 0.01
DT_NS = 10_000_000


def _core(n=4, mode="lockstep", total_steps=None, w_max=10.0, timeout=1.0, **kw):
    spec = ModelSpec(n=n)
    A, B, _, _ = state_space(spec)
    # Real time applies each command from its arrival: a plant that takes switch times.
    plant = ((LinearPlant(spec, DT, paper_initial_condition(spec)),) if mode == "realtime"
             else (*zoh(A, B, DT), paper_initial_condition(spec)))
    core = SimulatorCore(*plant, dt_ns=DT_NS, mode=mode, timeout=timeout,
                         total_steps=total_steps, kick_segment=n, kick_amplitude=0.1, w_max=w_max, **kw)
    return spec, core


def _cmd(core, i, step, u, now, frame=""):
    return core.on_command(i, [f"segment_{i:02d}"], [], [], [u], frame, step * DT_NS, now)


def _start(core, now=0.0):
    for i in range(1, core.n + 1):
        assert core.on_command(i, [f"segment_{i:02d}"], [], [], [], READY_FRAME, 0, now) == ()
    assert core.all_ready()
    core.started = True
    core.begin(now)


def test_lockstep_commands_reproduce_the_offline_loop():
    n = 4
    spec, core = _core(n, total_steps=50)
    K = np.hstack([-10.0 * np.eye(n), -10.0 * np.eye(n)])
    _start(core)
    t = 0.0
    while True:
        u = K @ core.beam.x
        for i in range(1, n + 1):
            assert _cmd(core, i, core.k, float(u[i - 1]), t) == ()
        assert core.due(t) and not core.timed_out(t)
        a = core.advance(t)
        if a.finished:
            break
        core.begin(t)
    assert core.k == 50 and core.run_status(0) == "completed"
    ref = simulate(spec, K, dt=DT, T=50 * DT)
    assert np.max(np.abs(core.beam.arrays(DT)["x"] - ref.x)) <= 1e-12 * np.max(np.abs(ref.x))


def test_applied_commands_name_what_was_applied_and_nan_where_zero_replaced_a_missing_one():
    n = 4
    _, core = _core(n, timeout=1.0)
    assert all(np.isnan(core.applied()))               # before the first step nothing was applied
    _start(core)
    for i in (1, 2, 4):
        _cmd(core, i, 0, 0.25 * i, 0.1)
    core.advance(1.0)                                  # segment 3 timed out: zero applied
    got = core.applied()
    assert got[:2] == [0.25, 0.5] and got[3] == 1.0 and np.isnan(got[2])
    assert core.beam.rec_u[-1][2] == 0.0


def test_a_silent_segment_gets_zero_after_the_timeout_and_is_revived():
    n = 4
    _, core = _core(n, timeout=1.0)
    _start(core)
    for i in (1, 2, 4):
        _cmd(core, i, 0, 1.0, 0.1)
    assert not core.due(0.5) and core.timed_out(1.0) and core.due(1.0)
    a = core.advance(1.0)
    assert [nt.kind for nt in a.notes] == ["missing"]
    assert core.beam.rec_u[-1].tolist() == [1.0, 1.0, 0.0, 1.0] and 3 in core.command_steps.dead
    core.begin(1.0)
    for i in (1, 2, 4):
        _cmd(core, i, 1, 1.0, 1.1)
    assert core.due(1.1)                      # a dead segment is not waited for again
    notes = _cmd(core, 3, 0, 2.0, 1.2)        # caught up to within one step: waited for again
    assert [nt.kind for nt in notes] == ["order"]
    a = core.advance(1.2)
    assert core.beam.rec_u[-1][2] == 0.0       # step 1 still ran without it (zero, counted missing)
    assert [nt.text for nt in a.notes if nt.kind == "revived"] == ["segment 3 is back from step 2 on"]
    core.begin(1.2)
    assert 3 not in core.command_steps.dead and not core.due(1.3)
    assert [nt.kind for nt in _cmd(core, 3, 2, 2.0, 1.3)] == []
    assert core.counters()["deaths"] == {"3": 1} and core.counters()["missing"] == {"3": 2}


def test_malformed_commands_are_counted_by_reason():
    _, core = _core(4)
    _start(core)
    notes = core.on_command(2, ["segment_03"], [], [], [1.0], "", 0, 0.0)
    assert [nt.kind for nt in notes] == ["malformed"] and core.malformed == {"name": 1}
    core.on_command(2, ["segment_02"], [], [], [float("nan")], "", 0, 0.0)
    core.undecodable(2, ValueError("bad CDR"))
    assert core.counters()["malformed"] == {"name": 1, "nonfinite": 1, "decode": 1}


def test_divergence_is_reported_at_its_step():
    n = 4
    _, core = _core(n, w_max=2.0)
    _start(core)
    for k in range(200):
        for i in range(1, n + 1):
            _cmd(core, i, core.k, 50.0, 0.0)   # a constant push: the beam leaves |w| <= 2 m
        a = core.advance(0.0)
        if a.diverged:
            break
        core.begin(0.0)
    assert a.diverged and core.beam.diverged_at == core.k
    assert core.run_status(1) == f"diverged at step {core.k}"
    assert any(nt.kind == "diverged" for nt in a.notes)


def test_events_and_statuses():
    _, core = _core(4, total_steps=10)
    _start(core)
    core.beam.queue("kick")
    for i in range(1, 5):
        _cmd(core, i, 0, 0.0, 0.0)
    a = core.advance(0.0)
    assert a.events == ["kick"] and [nt.kind for nt in a.notes] == ["event_kick"]
    assert core.counters()["events"] == [[1, 1, 4, 0.1]]
    assert core.run_status(0) == "interrupted at step 1" and core.run_status(3) == "segments not ready"
    with pytest.raises(ParameterError, match="mode"):
        _core(4, mode="fast")
    with pytest.raises(ParameterError, match="command_timeout_s"):
        _core(4, timeout=0.0)


def test_realtime_overrun_steps_hold_the_commands_and_are_not_late_periods():
    spec, core = _core(n=4, mode="realtime", timeout=0.5)
    _start(core)
    core.begin(0.0)
    for i in (1, 2, 3):
        _cmd(core, i, 0, 0.1 * i, 0.001)
    a = core.advance(0.01)                               # segment 4 late: held (0 before its first)
    assert not a.finished and core.k == 1
    core.begin(0.01)
    for i in (1, 2, 3, 4):
        _cmd(core, i, 1, 0.2 * i, 0.011)
    core.advance(0.02)
    core.overrun(0.035)
    core.overrun(0.035)
    c = core.counters()
    assert core.k == 4 and c["late_periods"] == 1 and c["overruns"] == 2 and c["missing"] == {}
    assert core.overruns().tolist() == [False, False, True, True]
    rows = core.rows()
    assert rows[0].tolist() == [0, 0, 0, 5] and rows[2].tolist() == [5, 5, 5, 5]
    u = np.array(core.beam.rec_u)
    assert np.array_equal(u[2], u[1]) and np.array_equal(u[3], u[1])     # the held commands


def test_realtime_commands_act_from_their_arrival_quantised_to_the_actuator_period():
    """A fake clock: step k's tick is t0 + k dt; a command arriving a s after it switches at the first
    actuator sample after a; a late one is held over the whole period; one taken after its period
    ended switches at dt (the held value of the next period)."""
    n, t0 = 4, 100.0
    spec, core = _core(n=n, mode="realtime", timeout=0.5, actuator_period=1e-4)
    _start(core, now=t0)                                   # step 0's sensors out at t0: its tick
    x0 = core.beam.x.copy()
    for i, a in ((1, 0.0032), (2, 0.00325), (3, 0.0104)):  # 3: taken by the drain after the tick
        _cmd(core, i, 0, 0.1 * i, t0 + a)
    core.advance(t0 + 0.0105)                              # segment 4 late: held (0 before its first)
    sw, arr = core.switches(), core.arrivals()
    assert sw.shape == arr.shape == (1, n)
    assert np.allclose(sw[0], [0.0033, 0.0033, DT, 0.0]) and sw[0, 2] == DT
    assert np.allclose(arr[0, :3], [0.0032, 0.00325, 0.0104]) and np.isnan(arr[0, 3])
    assert core.rows()[0].tolist() == [0, 0, 0, 5]
    # The beam: the previous command (zero before the first) held until the switch, then u.
    ref = LinearPlant(spec, DT, x0)
    ref.step(np.array([0.1, 0.2, 0.3, 0.0]), switch=[0.0033, 0.0033, DT, 0.0])
    assert np.allclose(core.beam.x, ref.x, rtol=0, atol=1e-15 * np.max(np.abs(x0)))
    assert not np.allclose(core.beam.x, LinearPlant(spec, DT, x0).step(np.array([0.1, 0.2, 0.3, 0.0])))
    # Step 1 (tick t0 + dt): all on time; the held values are step 0's applied commands.
    core.begin(t0 + 0.0106)
    for i in range(1, n + 1):
        _cmd(core, i, 1, -0.1 * i, t0 + DT + 0.0005 * i)
    core.advance(t0 + 2 * DT)
    assert np.allclose(core.switches()[1], [0.0006, 0.0011, 0.0016, 0.0021])
    ref.step(-0.1 * np.arange(1, n + 1), switch=core.switches()[1])
    assert np.allclose(core.beam.x, ref.x, rtol=0, atol=1e-15 * np.max(np.abs(x0)))
    # An overrun step: held commands, no switch, no arrival.
    core.overrun(t0 + 3.6 * DT)
    assert core.switches()[2].tolist() == [0.0] * n and np.all(np.isnan(core.arrivals()[2]))


def test_realtime_switch_times_need_a_plant_that_takes_them_and_a_valid_actuator_period():
    spec = ModelSpec(n=4)
    A, B, _, _ = state_space(spec)
    with pytest.raises(ParameterError, match="mode"):
        SimulatorCore(*zoh(A, B, DT), paper_initial_condition(spec), dt_ns=DT_NS, mode="realtime", timeout=1.0,
                      total_steps=None, kick_segment=4, kick_amplitude=0.1, w_max=10.0)
    for h in (0.0, -1.0, 0.02, float("nan")):
        with pytest.raises(ParameterError, match="actuator_period_s"):
            _core(mode="realtime", actuator_period=h)
    # Lockstep records no switch times (its steps are the offline loop's, bit for bit).
    _, core = _core(mode="lockstep")
    assert core.switches().shape == (0, 4)
