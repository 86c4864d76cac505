"""The recorder's topics (arm.recorder_core.recorded_topics) and its gap counting (GapCounter): from
publication sequence numbers, and on /arm/joint_states from the step stamps."""

import pytest

from arm.recorder_core import STEP_TOPIC, GapCounter, recorded_topics


def test_consecutive_numbers_are_no_gap_and_jumps_count_the_missing():
    g = GapCounter()
    for s in (1, 2, 3, 6, 7, 9):
        g.on_sample("/t", s)
    assert g.gaps == {"/t": 3} and g.received == {"/t": 6} and g.total_gaps() == 3


def test_from_start_counts_what_came_before_the_first_sample_on_chosen_topics_only():
    g = GapCounter(from_start={"/vol"})
    g.on_sample("/vol", 4)
    g.on_sample("/latched", 7)
    assert g.gaps == {"/vol": 3}
    assert GapCounter(from_start=False).on_sample("/vol", 4) == 0


def test_a_writer_that_starts_again_is_a_restart_not_a_loss():
    g = GapCounter(from_start=True)
    for s in (1, 2, 3, 1, 2):
        g.on_sample("/t", s)
    assert g.total_gaps() == 0 and g.restarts == {"/t": 1}


def test_multi_writer_topics_are_only_counted():
    g = GapCounter(single_writer={"/a"})
    for s in (1, 5, 2, 9):
        g.on_sample("/diagnostics", s)
    assert g.total_gaps() == 0 and g.received["/diagnostics"] == 4
    assert g.on_sample("/a", None) == 0


def test_latest_value_topics_count_superseded_samples_not_gaps():
    g = GapCounter(latest_only={"/clock"})
    for s in (1, 2, 5):
        g.on_sample("/clock", s)
    assert g.total_gaps() == 0 and g.superseded == {"/clock": 2}


def test_step_gaps_come_from_the_step_index_and_step_0_is_the_first_sample():
    g = GapCounter(from_start=True)
    for k in (0, 1, 2, 5, 6):
        g.on_step(STEP_TOPIC, k)
    assert g.gaps == {STEP_TOPIC: 2} and g.received == {STEP_TOPIC: 5}
    late = GapCounter(from_start=True)
    assert late.on_step(STEP_TOPIC, 3) == 3            # steps 0, 1, 2 never came
    assert GapCounter().on_step(STEP_TOPIC, 3) == 0    # a recorder started later counts from its first
    # The step topic is numbered by its stamps, also where only other topics are sequence-checked.
    g = GapCounter(from_start=True, single_writer={"/clock"})
    for k in (0, 1, 4):
        g.on_step(STEP_TOPIC, k)
    assert g.gaps == {STEP_TOPIC: 2} and g.expect_last(STEP_TOPIC, 4) == 0


def test_the_run_s_final_step_counts_the_missing_tail_once():
    g = GapCounter(from_start=True)
    for k in range(8):
        g.on_step(STEP_TOPIC, k)
    assert g.expect_last(STEP_TOPIC, 7) == 0
    assert g.expect_last(STEP_TOPIC, 10) == 3 and g.gaps == {STEP_TOPIC: 3}
    assert g.expect_last(STEP_TOPIC, 10) == 0           # not twice
    empty = GapCounter(from_start=True)
    assert empty.expect_last(STEP_TOPIC, 4) == 5 and empty.total_gaps() == 5   # steps 0..4, none received
    assert GapCounter().expect_last(STEP_TOPIC, 4) == 0


def test_the_aggregate_is_a_handful_of_topics_whatever_n_and_all_adds_3n_plus_1():
    for n in (3, 10, 40):
        agg = [t for t, *_ in recorded_topics(n)]
        assert agg == [STEP_TOPIC, "/clock", "/arm/beam_marker", "/diagnostics", "/arm/run_state", "/arm/roster"]
        every = [t for t, *_ in recorded_topics(n, "all")]
        assert every[:6] == agg and len(every) == 6 + 1 + 3 * n and len(set(every)) == len(every)
        assert "/arm/applied_commands" in every and f"/arm/segment_{n:02d}/command" in every
    kinds = {t: (typ, kind, stamped) for t, typ, kind, stamped in recorded_topics(10)}
    assert kinds[STEP_TOPIC] == ("sensor_msgs/msg/JointState", "joint_states", True)
    assert kinds["/arm/run_state"][2] is False
    with pytest.raises(ValueError, match="record='some'"):
        recorded_topics(10, "some")
