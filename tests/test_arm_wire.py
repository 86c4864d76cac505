"""arm.wire: the step topics' CDR against rclpy's own serializer (no DDS, no nodes)."""

import math
import random
import struct

import pytest

from arm.wire import decode_joint_state, encode_joint_state

serialization = pytest.importorskip("rclpy.serialization")
JointState = pytest.importorskip("sensor_msgs.msg").JointState

from rosio.cdr import cdr_size  # noqa: E402

TYPE = "sensor_msgs/msg/JointState"


def _bits(xs):
    return [struct.pack("<d", x) for x in xs]


def _random_message(rng):
    m = JointState()
    m.header.stamp.sec = rng.randint(-2**31, 2**31 - 1)
    m.header.stamp.nanosec = rng.randint(0, 2**32 - 1)
    m.header.frame_id = "".join(rng.choice("abé ") for _ in range(rng.randint(0, 7)))
    m.name = ["".join(rng.choice("xyzñ_0") for _ in range(rng.randint(0, 11))) for _ in range(rng.randint(0, 4))]
    for f in ("position", "velocity", "effort"):
        setattr(m, f, [rng.uniform(-1e3, 1e3) if rng.random() < 0.8 else
                       rng.choice([math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308])
                       for _ in range(rng.randint(0, 3))])
    return m


def _zero_padding(data) -> bytes:
    """``data`` with its XCDR1 alignment padding zeroed (rclpy leaves it uninitialised), walked
    independently of arm.wire: stamp, frame_id, names, three double sequences."""
    b = bytearray(data)
    p = 4 + 8

    def align(p, a):
        q = p + (-(p - 4) % a)
        b[p:q] = bytes(q - p)
        return q

    def string(p):
        p = align(p, 4)
        ln = struct.unpack_from("<I", b, p)[0]
        return p + 4 + ln
    p = string(p)
    p = align(p, 4)
    count = struct.unpack_from("<I", b, p)[0]
    p += 4
    for _ in range(count):
        p = string(p)
    for _ in range(3):
        p = align(p, 4)
        n = struct.unpack_from("<I", b, p)[0]
        p += 4
        if n:
            p = align(p, 8) + 8 * n
    assert p == len(b)
    return bytes(b)


def _fields(m):
    return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, list(m.name),
            list(m.position), list(m.velocity), list(m.effort))


def test_encode_and_decode_agree_with_rclpy_on_random_messages():
    rng = random.Random(7)
    for _ in range(2000):
        m = _random_message(rng)
        ref = serialization.serialize_message(m)
        ref = ref[:cdr_size(TYPE, ref)]
        mine = encode_joint_state(*_fields(m))
        # The same bytes but for the padding, which rclpy leaves uninitialised (zero here).
        assert mine == _zero_padding(ref)
        assert mine == _zero_padding(mine)
        back = serialization.deserialize_message(mine, JointState)
        assert _fields(back)[:4] == _fields(m)[:4]
        for a, b in zip(_fields(back)[4:], _fields(m)[4:]):
            assert _bits(a) == _bits(b)
        d = decode_joint_state(serialization.serialize_message(m))
        assert d is not None
        assert (d.sec, d.nanosec, d.frame_id, d.name) == _fields(m)[:4]
        assert d.stamp_ns == m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        for a, b in zip((d.position, d.velocity, d.effort), _fields(m)[4:]):
            assert _bits(a) == _bits(b)


def test_the_step_messages_are_byte_identical_to_rclpy():
    for frame, pos, vel, eff in (("", [0.1], [-2.5], []), ("fallback_left", [], [], [3.25]), ("", [], [], [])):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = 12, 340_000_000
        m.header.frame_id = frame
        m.name = ["segment_07"]
        m.position, m.velocity, m.effort = pos, vel, eff
        ref = serialization.serialize_message(m)
        mine = encode_joint_state(12, 340_000_000, frame, ("segment_07",), pos, vel, eff)
        assert mine == _zero_padding(ref[:cdr_size(TYPE, ref)])
        assert _fields(serialization.deserialize_message(mine, JointState)) == _fields(m)


@pytest.mark.parametrize("data", [
    b"", b"\x00\x01\x00", b"\x00\x00\x00\x00" + bytes(40),      # too short; big-endian encapsulation
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 50) + b"abc\x00",  # frame_id beyond the buffer
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 3) + b"a\x00\x00\x00" + struct.pack("<I", 1),  # inner NUL
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 1) + b"\x00\x00\x00\x00" + struct.pack("<I", 10**9),
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 2) + b"\xff\x00\x00\x00" + struct.pack("<I", 0),  # not UTF-8
])
def test_what_it_does_not_read_exactly_is_left_to_rclpy(data):
    assert decode_joint_state(data) is None


def test_a_truncated_step_message_is_left_to_rclpy():
    full = encode_joint_state(1, 2, "", ("segment_01",), (0.5,), (0.25,), ())
    assert decode_joint_state(full) is not None
    for cut in range(len(full)):
        assert decode_joint_state(full[:cut]) is None


def test_an_entry_that_is_not_a_number_is_refused():
    with pytest.raises(struct.error):
        encode_joint_state(0, 0, "", ("segment_01",), ("x",), (0.0,), ())


def _same(a, b):
    """Two decodings are the same: both None, or equal fields with bit-identical doubles."""
    if a is None or b is None:
        return a is None and b is None
    return tuple(a[:4]) == tuple(b[:4]) and all(_bits(x) == _bits(y) for x, y in zip(a[4:], b[4:]))


STEP_LAYOUTS = [("", ("segment_05",), (0.1,), (-2.5,), ()),       # sensor / state
                ("", ("segment_04",), (0.3,), (0.0,), ()),        # a neighbour's: same length
                ("nominal", ("segment_05",), (), (), (3.25,)),     # command
                ("fallback_left", ("segment_05",), (), (), (-1.0,)),
                ("arm_base", tuple(f"segment_{i:02d}" for i in range(1, 41)),    # /arm/joint_states
                 tuple(0.01 * i for i in range(40)), tuple(-0.02 * i for i in range(40)),
                 (math.nan,) * 3 + tuple(float(i) for i in range(37)))]


def test_a_learned_layout_is_read_from_its_template(monkeypatch):
    """Once a layout has been read in full, a payload of it is read without the full reading, and
    gives what rclpy's deserializer gives."""
    import arm.wire as wire
    for frame, names, pos, vel, eff in STEP_LAYOUTS:
        assert decode_joint_state(encode_joint_state(1, 2, frame, names, pos, vel, eff)) is not None
    full = wire._decode_full

    def no_full_reading(data):
        raise AssertionError("full reading of a learned layout")
    monkeypatch.setattr(wire, "_decode_full", no_full_reading)
    rng = random.Random(3)
    for _ in range(200):
        frame, names, pos, vel, eff = rng.choice(STEP_LAYOUTS)
        vals = [tuple(rng.choice([rng.uniform(-9, 9), math.nan, -math.inf, -0.0]) for _ in a) for a in (pos, vel, eff)]
        sec, nsec = rng.randint(-2**31, 2**31 - 1), rng.randint(0, 2**32 - 1)
        data = encode_joint_state(sec, nsec, frame, names, *vals)
        d = decode_joint_state(data)
        ref = serialization.deserialize_message(data, JointState)
        assert _same(d, _fields(ref)) and _same(d, full(data))
        assert d.stamp_ns == sec * 1_000_000_000 + nsec


def test_every_corrupted_step_payload_reads_as_the_full_reading_and_rclpy():
    """A template only matches a payload whose every byte outside the stamp and the doubles is the
    layout's: any other byte at any offset (the names, a length, the padding, the header) gets the
    full reading, and what the reader returns is what rclpy reads (None: rclpy is the judge)."""
    import arm.wire as wire
    for frame, names, pos, vel, eff in STEP_LAYOUTS[:4]:
        good = encode_joint_state(7, 10_000_000, frame, names, pos, vel, eff)
        assert decode_joint_state(good) is not None        # learned
        for off in range(len(good)):
            for value in {0x00, 0x01, 0x30, 0xFF, good[off] ^ 0x20} - {good[off]}:
                bad = bytearray(good)
                bad[off] = value
                bad = bytes(bad)
                d = decode_joint_state(bad)
                assert _same(d, wire._decode_full(bad)), (off, value)
                if d is not None:
                    assert _same(d, _fields(serialization.deserialize_message(bad, JointState))), (off, value)
        for extra in (b"\x00", b"\x00" * 8):                # stray bytes after the message: full reading
            assert _same(decode_joint_state(good + extra), wire._decode_full(good + extra))


def test_rclpy_payloads_with_their_own_padding_read_the_same():
    """rclpy's serializer leaves the padding uninitialised: such a payload misses the template and
    is read in full, with the same result."""
    rng = random.Random(11)
    for _ in range(300):
        m = _random_message(rng)
        data = serialization.serialize_message(m)
        assert _same(decode_joint_state(data), _fields(m))
        assert _same(decode_joint_state(data), _fields(m))      # again: from a template if it matched


def test_the_clock_is_byte_identical_to_rclpy():
    from arm.wire import encode_clock
    Clock = pytest.importorskip("rosgraph_msgs.msg").Clock
    for sec, nsec in ((0, 0), (12, 340_000_000), (2**31 - 1, 2**32 - 1), (-5, 7)):
        c = Clock()
        c.clock.sec, c.clock.nanosec = sec, nsec
        ref = serialization.serialize_message(c)
        assert encode_clock(sec, nsec) == ref[:cdr_size("rosgraph_msgs/msg/Clock", ref)]
        back = serialization.deserialize_message(encode_clock(sec, nsec), Clock)
        assert (back.clock.sec, back.clock.nanosec) == (sec, nsec)
    with pytest.raises(struct.error):
        encode_clock(2**31, 0)


def test_a_payload_that_misses_its_template_is_learned_from_once(monkeypatch):
    """rclpy's own payloads (uninitialised padding, stray bytes after the message) miss the
    template: they are read in full each time, but the layout is built at most once."""
    import arm.wire as wire
    built = []
    real = wire._template
    monkeypatch.setattr(wire, "_template", lambda *a: built.append(a) or real(*a))
    m = JointState()
    m.header.frame_id = "a frame only this test uses"
    m.name = ["segment_03"]
    m.position, m.velocity = [0.5], [0.25]
    data = serialization.serialize_message(m) + b"\x07" * 3      # stray bytes: never a template
    for _ in range(5):
        assert _same(decode_joint_state(data), _fields(m))
    assert len(built) <= 1
