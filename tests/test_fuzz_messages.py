"""Fuzzing of message validation and the lockstep bookkeeping (arm.messages, arm.lockstep, arm.segment).

Property: whatever arrives on a topic, validation either returns a :class:`arm.messages.Reading`
of finite floats on the step grid or raises :class:`common.errors.MessageError` with a reason from
``DROP_REASONS`` and a one-line message; nothing else escapes into a node callback. Deterministic:
``derandomize=True`` and a fixed example count, so every run tests the same inputs; failures
found once are pinned with ``@example``.
"""

import array
import math

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fuzz_budget import examples

from arm.control_law import SegmentLaw
from arm.lockstep import CommandSteps, SegmentSteps
from arm.messages import DROP_REASONS, KINDS, Reading, is_ready, parse, step_of
from arm.names import segment_label
from arm.segment import Notice, SegmentCore
from common.errors import MessageError

FUZZ = dict(derandomize=True, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])

N = 12
DT = 10_000_000          # 100 Hz
DTS = (DT, 33_333_333, 1, 1_000_000_000)

def _huge_int(sign: int) -> int:
    """A 5001-digit int, built on demand: hypothesis prints a strategy's constants when a test fails,
    and a literal of more than 4300 digits cannot be printed."""
    return sign * 10**5000


# -- strategies ---------------------------------------------------------------------------------

# A name: mostly labels of this arm (canonical or near misses), else any text or a non-string.
labels = st.one_of(
    st.integers(-3, 3 * N).map(lambda i: f"segment_{i:02d}"),
    st.integers(-3, 3 * N).map(lambda i: f"segment_{i}"),
    st.integers(0, 10**6).map(lambda i: f"segment_{i:08d}"),
    st.text(alphabet="0123456789\u0660\u0661\u0667 _+-\n", max_size=6).map(lambda s: "segment_" + s),
    st.text(max_size=12),
)
junk = st.one_of(st.none(), st.binary(max_size=12), st.integers(), st.floats(), st.booleans(),
                 st.lists(st.integers(), max_size=2), st.complex_numbers())
names = st.lists(st.one_of(labels, labels, labels, junk), max_size=3)

# A value: any double (NaN, inf, -0.0, subnormals, extremes), Python ints beyond double range,
# numpy scalars, and things that are not numbers at all.
doubles = st.one_of(st.floats(), st.sampled_from([-0.0, 5e-324, -5e-324, 2.2250738585072014e-308,
                                                  1.7976931348623157e308, -1.7976931348623157e308]))
values = st.one_of(doubles, doubles, st.integers(-10**400, 10**400), st.floats(width=32).map(np.float32),
                   st.text(alphabet="0123456789.e-nainf", max_size=6), junk)


@st.composite
def arrays(draw):
    """A JointState array: length 0, 1 (mostly) or 2, as list, tuple, array.array('d') or ndarray."""
    n = draw(st.sampled_from([0, 1, 1, 1, 2, 3]))
    xs = draw(st.lists(values, min_size=n, max_size=n))
    form = draw(st.sampled_from(["list", "tuple", "array", "ndarray"]))
    if form in ("array", "ndarray"):
        try:
            xs = [float(x) for x in xs]
        except (TypeError, ValueError, OverflowError):
            form = "list"               # only doubles fit a typed array
    if form == "tuple":
        return tuple(xs)
    if form == "array":
        return array.array("d", xs)
    if form == "ndarray":
        return np.array(xs, dtype=float)
    return xs


# A stamp: on the grid, off it, negative, huge, and non-integers (floats, NaN, numpy ints, None).
stamps = st.one_of(
    st.integers(-5, 10**6).map(lambda k: k * DT),
    st.integers(-2**70, 2**70), st.sampled_from([1, -1]).map(_huge_int),
    st.integers(0, 10**4).map(lambda k: k * DT + 1),
    st.integers(0, 2**62).map(np.int64),
    st.floats(), st.none(), st.booleans(), st.text(max_size=4),
)


def _assert_clean(e: MessageError):
    assert e.reason in DROP_REASONS, e.reason
    text = str(e)
    assert "\n" not in text and "\r" not in text, text
    assert len(text) < 400, len(text)


# -- parse ----------------------------------------------------------------------------------------

@settings(max_examples=examples(1500), **FUZZ)
@given(kind=st.sampled_from(KINDS), names=names, position=arrays(), velocity=arrays(), effort=arrays(),
       stamp=stamps, dt=st.sampled_from(DTS), expected=st.one_of(st.none(), st.integers(1, N)))
@example(kind="state", names=[b"segment_07"], position=[0.0], velocity=[0.0], effort=[], stamp=0, dt=DT,
         expected=None)                                   # bytes label: bytes.removeprefix(str) TypeError
@example(kind="state", names=["segment_07"], position=[10**400], velocity=[0.0], effort=[], stamp=0, dt=DT,
         expected=None)                                   # float(int) OverflowError
@example(kind="state", names=["segment_07"], position=[None], velocity=[0.0], effort=[], stamp=0, dt=DT,
         expected=None)                                   # float(None) TypeError
@example(kind="state", names=["segment_07"], position=["1.5"], velocity=[0.0], effort=[], stamp=0, dt=DT,
         expected=None)                                   # a numeric string was accepted as 1.5
@example(kind="state", names=["segment_07"], position=[0.0], velocity=[0.0], effort=[], stamp=2.0 * DT, dt=DT,
         expected=None)                                   # a float stamp gave a float step
@example(kind="state", names=["segment_07"], position=[0.0], velocity=[0.0], effort=[], stamp=None, dt=DT,
         expected=None)                                   # None < 0 TypeError
@example(kind="state", names=["segment_07"], position=[0.0], velocity=[0.0], effort=[], stamp=-10**5000, dt=DT,
         expected=None)                                   # str() of a 5000-digit int raises ValueError
@example(kind="state", names=["segment_" + "7" * 5000], position=[0.0], velocity=[0.0], effort=[], stamp=0,
         dt=DT, expected=None)                            # a flood-sized name stays a short line
def test_parse_returns_a_reading_or_raises_message_error(kind, names, position, velocity, effort, stamp, dt,
                                                         expected):
    """Any field content gives a Reading of finite floats on the step grid or a clean MessageError."""
    try:
        r = parse(kind, names, position, velocity, effort, stamp, n=N, dt_ns=dt, expected=expected)
    except MessageError as e:
        _assert_clean(e)
        return
    assert isinstance(r, Reading)
    assert names[0] == segment_label(r.segment, N)
    assert expected is None or r.segment == expected
    assert type(r.step) is int and r.step >= 0 and r.step * dt == stamp
    required = ("w", "v") if kind != "command" else ("u",)
    for f in ("w", "v", "u"):
        x = getattr(r, f)
        if f in required:
            assert type(x) is float and math.isfinite(x)
        else:
            assert x is None
    if kind == "command":
        assert len(position) == 0 and len(velocity) == 0 and r.u == float(effort[0])
    else:
        assert len(effort) == 0 and (r.w, r.v) == (float(position[0]), float(velocity[0]))


def test_negative_zero_and_subnormals_are_kept_exactly():
    """-0.0 and the smallest subnormal are finite doubles: kept bit for bit, not dropped."""
    r = parse("state", ["segment_03"], [-0.0], [5e-324], [], 4 * DT, n=N, dt_ns=DT, expected=3)
    assert math.copysign(1.0, r.w) == -1.0 and r.v == 5e-324 and r.step == 4


def test_non_numbers_and_non_integer_stamps_are_message_errors():
    """Values a typed JointState cannot carry are drops with the existing reasons, never accepted."""
    for bad in ("1.5", None, True, 1j, [1.0], 10**400):
        try:
            parse("state", ["segment_03"], [bad], [0.0], [], 0, n=N, dt_ns=DT)
        except MessageError as e:
            assert e.reason == "nonfinite", (bad, e)
        else:
            raise AssertionError(f"{bad!r} accepted as a position")
    for bad in (2.0 * DT, math.nan, None, True, "0"):
        try:
            step_of(bad, DT)
        except MessageError as e:
            assert e.reason == "stamp", (bad, e)
        else:
            raise AssertionError(f"{bad!r} accepted as a stamp")
    assert step_of(np.int64(3 * DT), DT) == 3


@settings(max_examples=examples(400), **FUZZ)
@given(kind=st.sampled_from(KINDS + ("other",)), frame=st.one_of(st.text(max_size=8), st.just("ready"), junk),
       position=arrays(), velocity=arrays(), effort=arrays())
@example(kind="command", frame="ready", position=np.zeros(2), velocity=np.zeros(0), effort=np.zeros(0))
def test_is_ready_is_a_plain_bool(kind, frame, position, velocity, effort):
    """The handshake test answers for any arrays (an ndarray of length 2 has no truth value)."""
    got = is_ready(kind, frame, position, velocity, effort)
    assert got is (kind == "command" and frame == "ready" and len(position) == len(velocity) == len(effort) == 0)


# -- the segment's protocol (what a node callback runs) ------------------------------------------

def _assert_bounded(buf, current):
    """A neighbour buffer holds no step older than the current one and at most four steps: the two
    newest kept before the first own sensor (a neighbour may be ahead) plus the current and next."""
    assert len(buf) <= (2 if current is None else 4), sorted(buf)
    if current is not None:
        assert min(buf, default=current) >= current, (sorted(buf), current)


events = st.one_of(
    st.tuples(st.just("sensor"), names, arrays(), arrays(), arrays(), stamps, st.floats(0, 100)),
    st.tuples(st.just("nb"), st.sampled_from([4, 6, 7]), names, arrays(), arrays(), arrays(), stamps),
    st.tuples(st.just("expire"), st.floats(0, 100), st.sampled_from([0.0, 0.5, 5.0])),
    st.tuples(st.just("command")),
)
# Well-formed traffic too, so the buffers are exercised beyond the first drop.
good = st.one_of(
    st.tuples(st.just("sensor"), st.just(["segment_05"]), st.just([0.1]), st.just([0.2]), st.just([]),
              st.integers(0, 6).map(lambda k: k * DT), st.floats(0, 100)),
    st.tuples(st.just("nb"), st.sampled_from([4, 6]), st.none(), st.just([0.1]), st.just([0.2]), st.just([]),
              st.integers(0, 8).map(lambda k: k * DT)),
)


@settings(max_examples=examples(400), **FUZZ)
@given(st.lists(st.one_of(events, good, good), max_size=15))
def test_segment_core_survives_any_traffic(seq):
    """No message makes a segment raise; every drop is counted under a known reason; the buffers stay
    bounded."""
    law = SegmentLaw((1.0, -10.0, 2.0), (0.5, -10.0, 0.25), 5, N, u_max=50.0)
    core = SegmentCore(law, DT)
    for ev in seq:
        if ev[0] == "sensor":
            _, nm, p, v, e, stamp, now = ev
            out, notes = core.on_sensor(nm, p, v, e, stamp, now)
        elif ev[0] == "nb":
            _, j, nm, p, v, e, stamp = ev
            nm = [segment_label(j, N)] if nm is None else nm
            notes = core.on_neighbour(j, nm, p, v, e, stamp)
        elif ev[0] == "expire":
            out, notes = core.expire(ev[1], ev[2])
        else:
            out, notes = core.try_command()
            if out is not None:
                assert math.isfinite(out.u) and abs(out.u) <= 50.0
        for note in notes:
            assert isinstance(note, Notice) and "\n" not in note.text
    st_ = core.steps
    assert set(core.malformed) <= set(DROP_REASONS) and set(st_.drops) <= set(DROP_REASONS)
    for buf in st_._nb.values():
        _assert_bounded(buf, st_.current)
    assert core.stats()["segment"] == 5


@settings(max_examples=examples(400), **FUZZ)
@given(st.lists(st.one_of(
    st.tuples(st.just("begin"), st.integers(0, 6), st.floats(0, 100)),
    st.tuples(st.just("cmd"), st.integers(1, 4), st.integers(-2, 8), st.floats(-1e3, 1e3), st.floats(0, 100)),
    st.tuples(st.just("resolve")),
    st.tuples(st.just("hold"), st.floats(0, 100), st.frozensets(st.integers(1, 4), max_size=2)),
    st.tuples(st.just("revive"), st.integers(1, 4)),
), max_size=30))
def test_command_steps_bookkeeping(seq):
    """The simulator's side: any order of commands, steps and timeouts gives N commands per step
    (lockstep ``resolve``, real-time ``hold``), each segment either got, late or missing, and only
    known drop reasons."""
    steps = CommandSteps(4)
    for ev in seq:
        if ev[0] == "begin":
            steps.begin(ev[1], ev[2])
        elif ev[0] == "cmd":
            steps.on_command(*ev[1:])
        elif ev[0] in ("resolve", "hold"):
            out = steps.resolve() if ev[0] == "resolve" else steps.hold(ev[1], 0.5, ev[2])
            assert len(out.u) == 4
            got = set(steps.got)
            assert got.isdisjoint(out.late) and got.isdisjoint(out.missing)
            assert got | set(out.late) | set(out.missing) == {1, 2, 3, 4}
            assert set(out.missing) <= steps.dead
            assert steps.dead.isdisjoint(out.late)             # late is not dead
            assert ev[0] == "hold" or out.late == ()            # lockstep holds nothing
            for i in out.missing:
                assert out.u[i - 1] == 0.0
        else:
            steps.revive(ev[1])
    assert set(steps.drops) <= set(DROP_REASONS)


@settings(max_examples=examples(400), **FUZZ)
@given(st.lists(st.one_of(
    st.tuples(st.just("sensor"), st.integers(-2, 8), st.floats(0, 100)),
    st.tuples(st.just("nb"), st.sampled_from([1, 3, 9]), st.integers(-2, 10)),
    st.tuples(st.just("expire"), st.floats(0, 100)),
    st.tuples(st.just("complete")),
), max_size=30))
def test_segment_steps_bookkeeping(seq):
    """Any interleaving keeps the buffers bounded and never waits on a dead neighbour."""
    ss = SegmentSteps((1, 3))
    for ev in seq:
        if ev[0] == "sensor":
            ss.on_sensor(ev[1], 0.0, 0.0, ev[2])
        elif ev[0] == "nb":
            ss.on_neighbour(ev[1], ev[2], 0.0, 0.0)
        elif ev[0] == "expire":
            ss.expire(ev[1], 1.0)
        elif ss.ready():
            ss.complete()
        assert not (set(ss.waiting_for()) & ss.dead)
        for buf in ss._nb.values():
            _assert_bounded(buf, ss.current)
    assert set(ss.drops) <= set(DROP_REASONS)
