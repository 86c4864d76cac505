"""A fault run's events as named records: kill, kick (with its recovery in three states), respawn."""

import numpy as np

from spawner.faults import RECOVERY_FRACTION, event_text, kick_recovery, run_events
from spawner.plot import _affected

DT = 0.01


def _decay(kick_k, steps=1000, tau=0.3, peak=0.02):
    t = np.arange(steps + 1) * DT
    w = np.zeros_like(t)
    after = t >= kick_k * DT
    w[after] = peak * np.exp(-(t[after] - kick_k * DT) / tau) * np.cos(8 * (t[after] - kick_k * DT))
    return t, w


def test_kick_recovery_three_states():
    t, w = _decay(200)
    r = kick_recovery(t, w, 200)
    assert r["recovery_status"] == "recovered" and r["peak_m"] == 0.02
    # the last time |w| >= 5 % of the peak: exp(-s / 0.3) |cos(8 s)| = 0.05
    s = np.arange(0, 8, DT)
    env = np.abs(np.exp(-s / 0.3) * np.cos(8 * s))
    assert abs(r["recovery_s"] - s[np.nonzero(env >= RECOVERY_FRACTION)[0][-1]]) < 1e-9
    # a window that ends before the tip is back: not recovered within it
    r2 = kick_recovery(t, w, 200, end=250)
    assert r2["recovery_status"] == "not recovered" and r2["recovery_s"] is None
    assert abs(r2["horizon_s"] - 0.49) < 1e-9
    r3 = kick_recovery(t, w, 200, unstable=True)
    assert r3["recovery_status"] == "unstable" and r3["recovery_s"] is None


def test_run_events_are_named_records_in_time_order():
    t, w = _decay(200)
    sim_events = np.array([[200, 1, 10, 0.1]])
    injected = [{"segment": 9, "planned_s": 1.0, "sim_time_s": 1.02}]
    outages = [{"segment": 9, "lost_at_s": 1.05, "back_at_s": 4.5, "steps": 345}]
    ev = run_events(sim_events, DT, t, w, injected=injected, respawned=[9], outages=outages)
    assert [e["kind"] for e in ev] == ["kill", "kick", "respawn"]
    kill, kick, resp = ev
    assert kill == {"kind": "kill", "t_s": 1.02, "segment": 9, "requested": True, "planned_s": 1.0}
    assert kick["t_s"] == 2.0 and kick["segment"] == 10 and kick["amplitude_m_s"] == 0.1
    assert kick["recovery_status"] == "recovered" and kick["recovery_s"] == kick_recovery(t, w, 200)["recovery_s"]
    assert resp["t_s"] == 4.5 and resp["segment"] == 9
    assert "kill of segment 9 at 1.02 s (requested" in event_text(kill)
    assert event_text(kick).startswith("kick of 0.1 m/s on segment 10 at 2.00 s: tip back within 5 %")
    assert "respawn of segment 9" in event_text(resp)


def test_an_unrequested_death_is_an_event_at_its_outage():
    t, w = _decay(200)
    outages = [{"segment": 5, "lost_at_s": 2.99, "back_at_s": 4.0, "steps": 101},
               {"segment": 5, "lost_at_s": 6.0, "back_at_s": None, "steps": 400}]
    ev = run_events(np.zeros((0, 4)), DT, t, w, respawned=[5], outages=outages,
                    deaths=[{"segment": 5, "exit_status": -9}, {"segment": 5, "exit_status": 1}])
    assert [(e["kind"], e["t_s"]) for e in ev] == [("death", 2.99), ("respawn", 4.0), ("death", 6.0)]
    assert ev[0] == {"kind": "death", "t_s": 2.99, "segment": 5, "requested": False, "exit_status": -9,
                     "t_basis": "first step without its command"}
    assert event_text(ev[0]) == "death of segment 5 (unrequested, exit status -9): no command from 2.99 s"
    # a death the run's rows never show (it came after the last step) has no time, and is still named
    ev = run_events(np.zeros((0, 4)), DT, t, w, deaths=[{"segment": 3, "exit_status": -11}])
    assert ev == [{"kind": "death", "t_s": None, "segment": 3, "requested": False, "exit_status": -11,
                   "t_basis": "first step without its command"}]
    assert _affected(ev, 10) == {1, 2, 3}


def test_diverged_run_makes_the_last_kick_unstable_and_a_reset_is_named():
    t, w = _decay(200)
    ev = run_events(np.array([[100, 0, 0, 0.0], [200, 1, 10, 0.1]]), DT, t, w, diverged=True)
    assert ev[0] == {"kind": "reset", "t_s": 1.0, "segment": None, "step": 100}
    assert ev[1]["recovery_status"] == "unstable"
    assert "tip unstable" in event_text(ev[1])


def test_plot_marks_the_segments_of_the_events():
    ev = [{"kind": "kill", "segment": 9, "t_s": 1.0}, {"kind": "kick", "segment": 10, "t_s": 2.0}]
    assert _affected(ev, 10) == {7, 8, 9}


def test_realtime_warning_names_both_rates_and_the_benchmark():
    from spawner.realtime import realtime_warning
    assert realtime_warning(n=10, layout="process-per-segment", rate_hz=25.0, steps=500, steps_per_s=24.99,
                            late_periods=2) is None
    w = realtime_warning(n=10, layout="process-per-segment", rate_hz=100.0, steps=1000, steps_per_s=72.4,
                         late_periods=52)
    assert w.startswith("warning: not real time: 72.4 steps/s against the design rate 100 Hz")
    assert "late periods 52 of 1000 (5.2 %" in w and "highest rate for N=10 process-per-segment is 100 Hz" in w
    # on rate but late: warned too; an N the benchmark has not measured says so
    w = realtime_warning(n=7, layout="one-process", rate_hz=20.0, steps=1000, steps_per_s=20.0, late_periods=11)
    assert "1.1 %" in w and "no real-time rate for N=7 one-process" in w
    # N = 20 holds 100 Hz only with the loop's processes at SCHED_FIFO: the warning says so
    w = realtime_warning(n=20, layout="process-per-segment", rate_hz=100.0, steps=600, steps_per_s=99.9,
                         late_periods=145)
    assert "highest rate for N=20 process-per-segment is 100 Hz (with --rt-priority 50 only" in w


def test_latency_warning_only_when_the_commands_came_later_than_the_design_holds():
    from spawner.realtime import latency_warning
    assert latency_warning(median_ms=3.1, p99_ms=10.6, tolerated_ms=10.0, rate_hz=100.0) is None
    assert latency_warning(median_ms=None, p99_ms=None, tolerated_ms=4.0, rate_hz=100.0) is None
    assert latency_warning(median_ms=20.0, p99_ms=40.0, tolerated_ms=None, rate_hz=100.0) is None
    w = latency_warning(median_ms=19.6, p99_ms=40.2, tolerated_ms=4.0, rate_hz=100.0)
    assert w.startswith("warning: commands arrived later than this design holds: median 19.60 ms (p99 40.20 ms)")
    assert "stable only up to a uniform 4.00 ms" in w and "at 100 Hz" in w
    # the boundary: equal is held
    assert latency_warning(median_ms=4.0, p99_ms=5.0, tolerated_ms=4.0, rate_hz=100.0) is None


def test_response_figure_with_events(tmp_path):
    from sim.params import ModelSpec
    from spawner.plot import plot_response
    n = 10
    t = np.arange(301) * DT
    x = np.zeros((301, 2 * n))
    x[:, n - 1] = np.exp(-t)
    u = np.zeros((300, n))
    ev = [{"kind": "kill", "segment": 9, "t_s": 1.0}, {"kind": "kick", "segment": 10, "t_s": 2.0},
          {"kind": "respawn", "segment": 9, "t_s": None}]
    s = {"settling_status": "settled", "tip_settling_s": 0.5, "horizon_s": 3.0, "events": ev}
    p = plot_response(tmp_path / "r.png", t, x, u, x, ModelSpec(n=n), s)
    assert p.read_bytes()[:4] == b"\x89PNG"


def test_a_kick_window_ends_before_the_next_event():
    t, w = _decay(200)
    w[250:] = 1.0                 # a reset at step 250 puts the beam back to a large deflection
    ev = run_events(np.array([[200, 1, 10, 0.1], [250, 0, 0, 0.0]]), DT, t, w)
    assert abs(ev[0]["horizon_s"] - 0.49) < 1e-9 and ev[0]["peak_m"] == 0.02
