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
