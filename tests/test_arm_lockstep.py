"""arm.lockstep: the step bookkeeping of segments and simulator, driven by hand."""

from arm.lockstep import CommandSteps, SegmentSteps


def test_segment_waits_for_both_neighbours_and_buffers_one_step_ahead():
    s = SegmentSteps((6, 8))
    assert s.on_sensor(0, 1.0, 0.0, now=0.0)
    assert s.waiting_for() == (6, 8) and not s.ready()
    assert s.on_neighbour(6, 0, 0.5, 0.0)
    # Neighbour 8 is already at step 1 (its sensor came first): kept for later.
    assert s.on_neighbour(8, 1, 0.7, 0.0)
    assert s.waiting_for() == (8,)
    assert s.on_neighbour(8, 0, 0.6, 0.0)
    assert s.ready()
    own, nb = s.inputs()
    assert own == (1.0, 0.0) and nb == {6: (0.5, 0.0), 8: (0.6, 0.0)}
    s.complete()
    assert not s.ready()
    assert s.on_sensor(1, 2.0, 0.0, now=0.01)
    assert s.waiting_for() == (6,)      # 8's step-1 state was buffered
    assert s.inputs()[1][8] == (0.7, 0.0)


def test_segment_drops_stale_future_duplicate():
    s = SegmentSteps((2,))
    s.on_sensor(5, 0.0, 0.0, now=0.0)
    assert not s.on_neighbour(2, 4, 0.0, 0.0)     # older than current
    assert not s.on_neighbour(2, 7, 0.0, 0.0)     # more than one step ahead
    assert s.on_neighbour(2, 6, 0.0, 0.0)
    assert not s.on_neighbour(2, 6, 0.0, 0.0)     # duplicate
    assert not s.on_sensor(5, 0.0, 0.0, now=0.0)  # duplicate sensor
    assert not s.on_sensor(3, 0.0, 0.0, now=0.0)  # stale sensor
    assert not s.on_neighbour(3, 5, 0.0, 0.0)     # not a neighbour
    assert dict(s.drops) == {"stale": 2, "future": 1, "duplicate": 2, "name": 1}


def test_segment_neighbour_timeout_then_revival():
    s = SegmentSteps((1, 3))
    s.on_sensor(0, 0.0, 0.0, now=10.0)
    s.on_neighbour(1, 0, 0.0, 0.0)
    assert s.expire(now=10.1, timeout=0.2) == ()
    assert s.expire(now=10.25, timeout=0.2) == (3,)
    assert s.ready() and s.inputs()[1][3] is None
    s.complete()
    # Dead neighbour is not waited for at the next step...
    s.on_sensor(1, 0.0, 0.0, now=10.3)
    s.on_neighbour(1, 1, 0.0, 0.0)
    assert s.ready()
    s.complete()
    # ...until it speaks again.
    s.on_sensor(2, 0.0, 0.0, now=10.4)
    assert s.on_neighbour(3, 2, 0.0, 0.0)
    assert 3 not in s.dead and s.revivals[3] == 1 and s.deaths[3] == 1


def test_segment_before_first_sensor_keeps_newest_two_steps():
    s = SegmentSteps((4,))
    for k in (10, 11, 12):
        s.on_neighbour(4, k, float(k), 0.0)
    s.on_sensor(12, 0.0, 0.0, now=0.0)
    assert s.inputs()[1][4] == (12.0, 0.0)


def test_simulator_lockstep_missing_segment_gets_zero_and_is_not_waited_for():
    c = CommandSteps(3)
    c.begin(0, now=0.0)
    assert c.on_command(1, 0, 1.0, now=0.0) and c.on_command(3, 0, 3.0, now=0.0)
    assert not c.complete() and c.waiting_for() == (2,)
    out = c.resolve()
    assert out.u == [1.0, 0.0, 3.0] and out.missing == (2,)
    c.begin(1, now=0.6)
    c.on_command(1, 1, 1.0, now=0.6)
    c.on_command(3, 1, 3.0, now=0.6)
    assert c.complete()                     # 2 is dead: not waited for
    assert not c.on_command(1, 0, 1.0, now=0.6)   # stale
    assert not c.on_command(1, 2, 1.0, now=0.6)   # future
    assert not c.on_command(1, 1, 1.0, now=0.6)   # duplicate
    c.resolve()
    c.begin(2, now=0.7)
    c.revive(2)
    assert c.waiting_for() == (1, 2, 3)
    assert dict(c.missing) == {2: 2} and dict(c.deaths) == {2: 1}


def test_simulator_realtime_holds_a_late_command_and_declares_death_only_after_silence():
    """Late is not dead: a command not in at the tick is held; a segment is dead only after S s
    without any sample on its topic, or when its writer left the graph (``gone``)."""
    c = CommandSteps(3)
    c.begin(0, now=0.0)
    c.on_command(1, 0, 1.0, now=0.001)
    c.on_command(2, 0, 2.0, now=0.001)
    out = c.hold(now=0.01, timeout=0.5)                  # 3 never sent: held 0, late, not dead
    assert out.u == [1.0, 2.0, 0.0] and out.late == (3,) and out.missing == () and c.dead == set()
    t = 0.01
    for k in range(1, 30):                               # 2 stopped for 0.29 s: held, late
        c.begin(k, now=t)
        c.on_command(1, k, 1.5, now=t + 0.001)
        c.on_command(3, k, 3.0, now=t + 0.001)
        t += 0.01
        out = c.hold(now=t, timeout=0.5)
        assert out.u == [1.5, 2.0, 3.0] and out.late == (2,) and out.missing == ()
    assert c.dead == set() and c.late[2] == 29
    c.begin(30, now=t)
    c.on_command(1, 30, 1.5, now=t)
    out = c.hold(now=0.52, timeout=0.5, gone=(3,))       # 2 silent for 0.519 s; 3 left the graph
    assert out.u == [1.5, 0.0, 0.0] and set(out.missing) == {2, 3} and dict(c.deaths) == {2: 1, 3: 1}
    out = c.held()                                       # an overrun step: held, the dead get zero
    assert out.u == [1.5, 0.0, 0.0] and out.late == () and set(out.missing) == {2, 3}


def test_segment_revives_a_late_neighbour_that_caught_up():
    s = SegmentSteps((2,))
    s.on_sensor(0, 0.0, 0.0, now=0.0)
    s.expire(now=1.0, timeout=0.5)
    assert s.dead == {2} and s.ready()
    s.complete()
    for k in (1, 2):
        s.on_sensor(k, 0.0, 0.0, now=1.0)
        assert s.ready()                   # dead: not waited for
        s.complete()
    assert not s.on_neighbour(2, 0, 0.0, 0.0) and s.dead == {2}     # two steps behind: still dead
    assert not s.on_neighbour(2, 1, 0.0, 0.0)                       # one behind: too late...
    assert s.dead == set() and s.revivals[2] == 1                   # ...but caught up: revived
    s.on_sensor(3, 0.0, 0.0, now=1.1)
    assert s.waiting_for() == (2,)


def test_a_neighbour_silent_across_steps_times_out_in_real_time():
    """Sensors every 10 ms, neighbour timeout 50 ms: a neighbour that stays silent still expires
    (its waiting time runs across steps), and one that answers each step never does."""
    from arm.lockstep import SegmentSteps
    st = SegmentSteps((1, 3))
    t = 0.0
    for k in range(4):                       # both neighbours answer: nothing overdue
        st.on_sensor(k, 0.0, 0.0, t)
        st.on_neighbour(1, k, 0.0, 0.0)
        st.on_neighbour(3, k, 0.0, 0.0)
        assert st.ready() and st.overdue(t + 0.009, 0.05) == ()
        st.complete()
        t += 0.01
    t_silent = t
    for k in range(4, 12):                   # neighbour 3 falls silent; sensors keep coming
        st.on_sensor(k, 0.0, 0.0, t)
        st.on_neighbour(1, k, 0.0, 0.0)
        late = st.expire(t + 0.009, 0.05)
        if t + 0.009 - t_silent >= 0.05:
            assert late == (3,) and 3 in st.dead
            break
        assert late == ()
        t += 0.01
    else:
        raise AssertionError("the silent neighbour never timed out")
