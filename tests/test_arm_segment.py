"""arm.segment: one segment's protocol without ROS (message in -> state/command out, counters, notices)."""

import math

import pytest

from arm.control_law import SegmentLaw
from arm.names import segment_label
from arm.segment import CommandOut, SegmentCore, StateOut, Throttle

DT = 10_000_000          # 100 Hz, ns
KW, KV = (-1.0, -10.0, -1.0), (-0.5, -10.0, -0.5)


def core(i=2, n=3, u_max=math.inf):
    return SegmentCore(SegmentLaw(KW, KV, i, n, u_max), DT)


def lab(i, n=3):
    return [segment_label(i, n)]


def sensor(c, k, w, v, now=0.0, i=None):
    return c.on_sensor(lab(i or c.index), [w], [v], [], k * DT, now)


def state(c, j, k, w, v):
    return c.on_neighbour(j, lab(j), [w], [v], [], k * DT)


def test_middle_segment_publishes_state_then_command_equal_to_its_row():
    c = core()
    out, notes = sensor(c, 0, 0.1, 0.2)
    assert out == StateOut(0, 0.1, 0.2) and notes == ()
    assert c.try_command() == (None, ())            # neighbours not in yet
    assert state(c, 1, 0, 0.3, 0.4) == ()
    assert c.try_command() == (None, ())
    assert state(c, 3, 0, 0.5, 0.6) == ()
    cmd, notes = c.try_command()
    # Row i of K @ x by hand: K1 row (-1, -10, -1) . (0.3, 0.1, 0.5), K2 row (-0.5, -10, -0.5) . (0.4, 0.2, 0.6)
    want = (-0.3 - 1.0 - 0.5) + (-0.2 - 2.0 - 0.3)
    assert cmd.step == 0 and cmd.u == pytest.approx(want, rel=1e-15) and notes == ()
    assert c.try_command() == (None, ())            # one command per step
    assert c.stats()["commands"] == 1 and c.stats()["last_step"] == 0


def test_neighbour_one_step_ahead_is_kept_for_the_next_step():
    c = core()
    sensor(c, 0, 0.0, 0.0)
    state(c, 1, 0, 0.0, 0.0)
    state(c, 3, 0, 0.0, 0.0)
    assert c.try_command()[0] == CommandOut(0, 0.0)
    assert state(c, 1, 1, 1.0, 0.0) == ()            # arrives before our own sensor of step 1
    assert state(c, 3, 1, 0.0, 0.0) == ()
    sensor(c, 1, 0.0, 0.0)
    cmd, _ = c.try_command()
    assert cmd.step == 1 and cmd.u == pytest.approx(-1.0)


def test_malformed_messages_are_counted_and_reported_never_raised():
    c = core()
    out, notes = c.on_sensor(lab(2), [math.nan], [0.0], [], 0, 0.0)
    assert out is None and notes[0].kind == "malformed" and "nonfinite" in c.stats()["malformed"]
    out, notes = c.on_sensor(lab(3), [0.0], [0.0], [], 0, 0.0)        # another segment's name
    assert out is None and notes[0].kind == "malformed" and c.stats()["malformed"]["name"] == 1
    notes = c.on_neighbour(1, lab(1), [0.0, 1.0], [0.0], [], 0)       # wrong length
    assert notes[0].kind == "malformed" and c.stats()["malformed"]["length"] == 1
    notes = c.on_neighbour(1, lab(1), [0.0], [0.0], [], DT + 1)        # off the step grid
    assert c.stats()["malformed"]["stamp"] == 1
    assert c.stats()["commands"] == 0


def test_stale_sensor_is_an_order_notice():
    c = core()
    sensor(c, 5, 0.0, 0.0)
    out, notes = sensor(c, 4, 0.0, 0.0)
    assert out is None and notes[0].kind == "order" and c.stats()["dropped"]["stale"] == 1


def test_saturation_clips_counts_and_reports():
    c = core(i=1, n=2, u_max=1.0)
    c.on_sensor(lab(1, 2), [1.0], [0.0], [], 0, 0.0)
    c.on_neighbour(2, lab(2, 2), [0.0], [0.0], [], 0)
    cmd, notes = c.try_command()
    assert cmd.u == -1.0 and notes[0].kind == "saturated"
    s = c.stats()
    assert s["saturated"] == 1 and s["max_abs_u"] == 1.0


def test_silent_neighbour_is_dropped_after_the_timeout_and_the_row_goes_on():
    c = core()
    sensor(c, 0, 1.0, 0.0, now=10.0)
    state(c, 1, 0, 0.0, 0.0)
    assert not c.timeout_due(10.1, 0.2)
    assert c.expire(10.1, 0.2) == (None, ())
    assert c.timeout_due(10.25, 0.2)
    cmd, notes = c.expire(10.25, 0.2)
    assert notes[0].kind == "silent" and "[3]" in notes[0].text
    assert cmd == CommandOut(0, -10.0, "right_lost")  # only the own and left terms: -10 * 1.0
    s = c.stats()
    assert s["neighbour_deaths"] == {"3": 1} and s["steps_with_dropped_terms"] == 1


def test_throttle_lets_one_report_per_kind_per_interval():
    t = Throttle(5.0)
    assert t.allow("a", 100.0) and not t.allow("a", 104.9) and t.allow("b", 104.9)
    assert t.allow("a", 105.0)
    assert all(Throttle(0.0).allow("a", 1.0) for _ in range(3))


# -- reconfiguration -------------------------------------------------------------------------
BANDS = {"nominal": (KW, KV), "left_lost": ((0.0, -12.0, -1.0), (0.0, -11.0, -0.5)),
         "right_lost": ((-1.0, -13.0, 0.0), (-0.5, -12.0, 0.0)), "both_lost": ((0.0, -14.0, 0.0), (0.0, -13.0, 0.0))}


def ft_core(reconfigure=True, recover=3):
    return SegmentCore(SegmentLaw(KW, KV, 2, 3), DT, bands=BANDS, reconfigure=reconfigure, recover_steps=recover)


def _step(c, k, now, left=True, right=True, w=1.0, v=0.0):
    sensor(c, k, w, v, now=now)
    if left:
        state(c, 1, k, 0.5, 0.0)
    if right:
        state(c, 3, k, 0.25, 0.0)
    out, notes = c.try_command()
    if out is None:
        out, more = c.expire(now + 1.0, 0.2)
        notes += more
    return out, notes


def test_a_lost_neighbour_switches_to_the_fallback_row_and_back_after_m_on_time_steps():
    c = ft_core(recover=3)
    out, _ = _step(c, 0, 0.0)
    assert out.mode == "nominal" and out.u == -1.0 * 0.5 - 10.0 * 1.0 - 1.0 * 0.25
    out, notes = _step(c, 1, 10.0, right=False)            # neighbour 3 silent past the timeout
    assert out.mode == "right_lost" and out.u == -1.0 * 0.5 - 13.0 * 1.0
    assert [n.kind for n in notes][:2] == ["silent", "mode"] and c.switches == 1
    for k in (2, 3):                                        # back on time, but not for M steps yet
        out, notes = _step(c, k, 20.0 + k)
        assert out.mode == "right_lost" and out.u == -1.0 * 0.5 - 13.0 * 1.0
    out, notes = _step(c, 4, 30.0)                          # the third on-time step: nominal again
    assert out.mode == "nominal" and c.switches == 2 and any(n.kind == "mode" for n in notes)
    s = c.stats()
    assert s["mode"] == "nominal" and s["switches"] == 2 and s["mode_steps"] == {"nominal": 2, "right_lost": 3}


def test_one_late_message_does_not_flip_the_row_every_step():
    c = ft_core(recover=3)
    _step(c, 0, 0.0)
    modes = []
    for k in range(1, 13):                                  # right neighbour late every third step
        out, _ = _step(c, k, 10.0 * k, right=(k % 3 != 1))
        modes.append(out.mode)
    assert c.switches <= 2 * 4 and modes.count("nominal") < modes.count("right_lost")
    assert all(m != "nominal" for m in modes[:3])


def test_both_neighbours_lost_and_the_end_segments():
    c = ft_core()
    _step(c, 0, 0.0)
    out, _ = _step(c, 1, 10.0, left=False, right=False)
    assert out.mode == "both_lost" and out.u == -14.0 * 1.0
    end = SegmentCore(SegmentLaw((0.0, -10.0, -1.0), (0.0, -10.0, -0.5), 1, 3), DT,
                      bands={"nominal": ((0.0, -10.0, -1.0), (0.0, -10.0, -0.5)),
                             "left_lost": ((0.0, -10.0, -1.0), (0.0, -10.0, -0.5)),
                             "right_lost": ((0.0, -11.0, 0.0), (0.0, -9.0, 0.0)),
                             "both_lost": ((0.0, -11.0, 0.0), (0.0, -9.0, 0.0))})
    sensor(end, 0, 1.0, 1.0, now=0.0, i=1)
    out, _ = end.expire(1.0, 0.2)
    assert out.mode == "right_lost" and out.u == -11.0 - 9.0


def test_without_reconfiguration_the_lost_terms_are_dropped_and_return_at_once():
    c = ft_core(reconfigure=False)
    assert not c.reconfigure
    _step(c, 0, 0.0)
    out, _ = _step(c, 1, 10.0, right=False)
    assert out.mode == "right_lost" and out.u == -1.0 * 0.5 - 10.0 * 1.0    # nominal row, terms dropped
    out, _ = _step(c, 2, 20.0)
    assert out.mode == "nominal"                          # no M-step wait without fallback rows
    level, msg, values = c.diagnostic()
    assert level == 0 and dict(values)["switches"] == "2" and dict(values)["reconfigure"] == "false"


def test_diagnostic_names_the_mode():
    c = ft_core()
    _step(c, 0, 0.0)
    _step(c, 1, 10.0, right=False)
    level, msg, values = c.diagnostic()
    assert level == 1 and "fallback row right_lost" in msg and dict(values)["lost_neighbours"] == "3"
    import pytest as _pt
    with _pt.raises(Exception, match="recover_steps"):
        SegmentCore(SegmentLaw(KW, KV, 2, 3), DT, bands=BANDS, recover_steps=0)


def test_the_status_and_the_stats_file_give_the_same_results():
    from arm.segment import RESULT_KEYS, result_of_stats, result_of_status
    c = ft_core()
    _step(c, 0, 0.0)
    _step(c, 1, 10.0, right=False)
    c.on_sensor(["bogus"], [0.0], [0.0], [], 2 * DT, 10.0)     # one malformed sensor
    from_status = result_of_status(dict(c.diagnostic()[2]))
    from_stats = result_of_stats(c.stats())
    assert tuple(from_stats) == RESULT_KEYS and from_status == from_stats, (from_status, from_stats)
    assert from_stats["lost_neighbours"] == [3] and from_stats["mode"] == "right_lost" and from_stats["malformed"] == 1
    # A status is network data: what is missing or not a number is None, never an exception.
    bad = result_of_status({"commands": "x", "lost_neighbours": "1,a", "mode": "m" * 100})
    assert bad["commands"] is None and bad["lost_neighbours"] is None and len(bad["mode"]) == 40
    assert bad["switches"] is None


def test_summary_segment_results_take_stats_then_statuses_then_none():
    from spawner.plan import parse_plan
    from spawner.summary import segment_results
    plan = parse_plan({"n": 3, "hosts": {"s": {"address": "10.0.0.1", "simulator": True, "segments": "1"},
                                         "a": {"address": "10.0.0.2", "segments": "2-3"}}}, "p")
    stats = [{"segment": 1, "commands": 5, "saturated": 1, "malformed": {"name": 2}, "dropped": {"stale": 1},
              "mode": "nominal", "switches": 0, "lost_neighbours": []}]
    statuses = {"1": {"values": {"commands": "4"}, "final": False},
                "2": {"values": {"commands": "5", "saturated": "0", "malformed": "0", "dropped": "3",
                                 "mode": "left_lost", "switches": "1", "lost_neighbours": "1", "final": "true"},
                      "final": True}}
    r = segment_results(3, stats, statuses, plan)
    assert r["1"] == {"source": "stats", "final": None, "commands": 5, "saturated": 1, "malformed": 2, "dropped": 1,
                      "mode": "nominal", "switches": 0, "lost_neighbours": [], "host": "s"}
    assert r["2"]["source"] == "diagnostics" and r["2"]["final"] is True and r["2"]["lost_neighbours"] == [1]
    assert r["2"]["host"] == "a" and r["2"]["dropped"] == 3
    assert r["3"]["source"] == "none" and r["3"]["commands"] is None and r["3"]["host"] == "a"


# -- real time: late is not dead (docs/GRAPH.md, "Real time") ----------------------------
def rt_core(recover=3):
    return SegmentCore(SegmentLaw(KW, KV, 2, 3), DT, bands=BANDS, recover_steps=recover, realtime=True,
                       neighbour_deadline_periods=0.6)


def rt_state(c, j, k, w, now):
    return c.on_neighbour(j, lab(j), [w], [0.0], [], k * DT, now)


def test_realtime_deadline_is_relative_to_the_own_sensor_and_a_late_neighbour_uses_its_newest_state():
    c = rt_core()
    sensor(c, 0, 1.0, 0.0, now=0.0)
    rt_state(c, 1, 0, 0.5, 0.001)
    rt_state(c, 3, 0, 0.25, 0.002)
    out, _ = c.try_command()
    assert out.step == 0 and out.mode == "nominal"
    sensor(c, 1, 1.0, 0.0, now=0.013)                      # the sensor came 3 ms late: the deadline follows it
    rt_state(c, 1, 1, 0.5, 0.014)
    assert c.deadline() == pytest.approx(0.013 + 0.006)
    assert c.at_deadline(0.0185) == (None, ())              # before the deadline: nothing
    out, notes = c.at_deadline(0.019)                       # neighbour 3's state for step 1 not in
    # its newest state (step 0, w = 0.25) in the nominal row: one sample late, not lost
    assert out.step == 1 and out.mode == "nominal" and out.u == -1.0 * 0.5 - 10.0 * 1.0 - 1.0 * 0.25
    assert notes[0].kind == "late_neighbour" and c.late_neighbour_steps == 1 and c.switches == 0
    assert rt_state(c, 3, 1, 0.3, 0.020) == ()              # in after the deadline: no order notice
    assert c.stats()["late_neighbour_steps"] == 1


def test_realtime_a_neighbour_stopped_for_0_2_s_is_late_not_lost_and_a_silent_one_is_lost():
    c = rt_core()
    t = 0.0
    for k in range(40):                                     # neighbour 3 silent from 0.1 s to 0.3 s
        sensor(c, k, 1.0, 0.0, now=t)
        rt_state(c, 1, k, 0.5, t + 0.001)
        if not 10 <= k < 30:
            rt_state(c, 3, k, 0.25, t + 0.002)
        out, _ = c.try_command()
        if out is None:
            out, _ = c.check_silence(t + 0.006, 0.4)
            assert out is None
            out, _ = c.at_deadline(t + 0.006)
        assert out is not None and out.mode == "nominal"
        t += 0.01
    assert c.switches == 0 and c.late_neighbour_steps == 20 and c.steps.dead == set()
    # Silent for 0.4 s: lost (fallback row); a writer that left the graph (lease expired): at once.
    for k in range(40, 90):
        sensor(c, k, 1.0, 0.0, now=t)
        rt_state(c, 1, k, 0.5, t + 0.001)
        out, _ = c.try_command()
        if out is None:
            out, _ = c.check_silence(t + 0.006, 0.4)
        if out is None:
            out, _ = c.at_deadline(t + 0.006)
        t += 0.01
        if out.mode != "nominal":
            break
    assert out.mode == "right_lost" and c.switches == 1 and 3 in c.steps.dead
    assert (t - 0.4) == pytest.approx(0.4, abs=0.015)     # 0.4 s after its last state (step 39)
    c2 = rt_core()
    sensor(c2, 0, 1.0, 0.0, now=0.0)
    rt_state(c2, 3, 0, 0.25, 0.001)
    out, notes = c2.check_silence(0.002, 0.4, gone=(1,))
    assert out.mode == "left_lost" and notes[0].kind == "silent"
