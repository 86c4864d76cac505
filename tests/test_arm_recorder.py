"""The recorder's gap counting (arm.recorder.GapCounter) from publication sequence numbers."""

from arm.recorder import GapCounter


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
