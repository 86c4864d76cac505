"""arm.messages: JointState content validation (ROS-free)."""

import math

import pytest

from arm.messages import dt_ns_of_rate, is_ready, parse, stamp_of_step, stamp_to_ns, step_of
from common.errors import MessageError

DT = 10_000_000  # 100 Hz


def test_dt_and_stamps_are_exact_integers():
    assert dt_ns_of_rate(100.0) == DT
    assert dt_ns_of_rate(30.0) == 33_333_333
    for k in (0, 1, 99, 100, 12345):
        sec, ns = stamp_of_step(k, DT)
        assert step_of(stamp_to_ns(sec, ns), DT) == k


def test_valid_messages():
    r = parse("sensor", ["segment_07"], [0.5], [-0.25], [], 7 * DT, n=40, dt_ns=DT, expected=7)
    assert (r.segment, r.step, r.w, r.v, r.u) == (7, 7, 0.5, -0.25, None)
    r = parse("command", ["segment_07"], [], [], [1.5], 3 * DT, n=40, dt_ns=DT, expected=7)
    assert (r.step, r.u) == (3, 1.5)


@pytest.mark.parametrize("kind,names,pos,vel,eff,stamp,reason", [
    ("state", ["segment_07"], [math.nan], [0.0], [], 0, "nonfinite"),
    ("state", ["segment_07"], [0.0], [math.inf], [], 0, "nonfinite"),
    ("command", ["segment_07"], [], [], [-math.inf], 0, "nonfinite"),
    ("state", ["segment_07"], [0.0, 1.0], [0.0], [], 0, "length"),
    ("state", ["segment_07"], [0.0], [], [], 0, "length"),
    ("command", ["segment_07"], [], [], [], 0, "length"),
    ("command", ["segment_07"], [1.0], [], [1.0], 0, "length"),
    ("state", [], [0.0], [0.0], [], 0, "length"),
    ("state", ["segment_08"], [0.0], [0.0], [], 0, "name"),
    ("state", ["segment_7"], [0.0], [0.0], [], 0, "name"),
    ("state", ["segment_41"], [0.0], [0.0], [], 0, "name"),
    ("state", ["segment_07"], [0.0], [0.0], [], DT + 1, "stamp"),
    ("state", ["segment_07"], [0.0], [0.0], [], -DT, "stamp"),
])
def test_malformed_messages_are_named(kind, names, pos, vel, eff, stamp, reason):
    with pytest.raises(MessageError) as e:
        parse(kind, names, pos, vel, eff, stamp, n=40, dt_ns=DT, expected=7)
    assert e.value.reason == reason


def test_ready_handshake():
    assert is_ready("command", "ready", [], [], [])
    assert not is_ready("command", "ready", [], [], [0.0])
    assert not is_ready("state", "ready", [], [], [])
    assert not is_ready("command", "", [], [], [])


def test_the_fast_path_reads_as_the_general_path():
    # The first message of a label goes the general path (and teaches the fast path the label); the
    # same message again may go the fast path: the same Reading, or the same error.
    import math as _m
    import random as _r
    from arm import messages as M
    rng = _r.Random(3)
    values = [0.25, -1e-300, 7.0, _m.nan, _m.inf, 1, True, "0.5", None, 2**1100]
    labels = ["segment_03", "segment_3", "segment_04", b"segment_03", "segment_11"]
    for _ in range(3000):
        M._LABELS.clear()
        kind = rng.choice(["sensor", "state", "command"])
        names = [rng.choice(labels)] if rng.random() < 0.9 else []
        arrs = [[rng.choice(values) for _ in range(rng.choice([0, 1, 1, 1, 2]))] for _ in range(3)]
        stamp = rng.choice([30_000_000, 30_000_001, -10_000_000, 2**63, True, 5.0 * 10_000_000, 0])
        expected = rng.choice([None, 3, 4])
        out = []
        for _ in range(2):
            try:
                out.append(M.parse(kind, names, *arrs, stamp, n=10, dt_ns=10_000_000, expected=expected))
            except Exception as e:  # noqa: BLE001
                out.append((type(e), getattr(e, "reason", None), str(e)))
        assert out[0] == out[1]
