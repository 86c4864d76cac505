"""The rosbag2/MCAP writer (rosio.writer and the rosio modules it uses, rosio.reindex) and the
interface loader it shares with the CLI.

Every bag is read back by two independent readers: ``rosbags`` (rosbag2 directory + its own
CDR deserialiser with the Jazzy type store) and ``mcap_ros2`` (decoding with the schema text we
wrote, which checks the ros2msg complete definition).
"""

import json
from collections import Counter
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from rosio import interfaces
from common import atomic as atomic_module
from rosio import metadata as metadata_module
from rosio import writer as writer_module
from rosio.cdr import cdr_size
from rosio.metadata import qos_profiles_yaml
from rosio.writer import BagWriter

from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from mcap_ros2.reader import read_ros2_messages  # noqa: E402

from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402
from geometry_msgs.msg import Point  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[1]
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _state(k):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 10_000_000, 1_000_000_000)
    m.name = ["segment_07"]
    m.position = [0.001 * k]
    m.velocity = [-0.5 * k]
    m.effort = [] if k % 3 else [2.5]
    return m


def _marker(k):
    mk = Marker()
    mk.header.frame_id = "world"
    mk.type = Marker.LINE_STRIP
    mk.points = [Point(x=0.1 * i, y=0.0, z=-0.01 * k) for i in range(k)]
    mk.text = "x" * k
    return mk


def test_complete_definition_follows_rosbag2_encoding():
    text = interfaces.complete_definition("sensor_msgs/msg/JointState")
    own = (Path(sys.prefix) / "share/sensor_msgs/msg/JointState.msg").read_text()
    # top-level text first with no delimiter, then one block per dependency (rosbag2
    # docs/message_definition_encoding.md)
    assert text.startswith(own.rstrip("\n"))
    assert text.count("=" * 80 + "\nMSG: ") == 2
    assert "\nMSG: std_msgs/msg/Header\n" in text
    assert "\nMSG: builtin_interfaces/msg/Time\n" in text
    assert interfaces.dependencies("visualization_msgs/msg/Marker")[:2] == [
        "std_msgs/msg/Header", "builtin_interfaces/msg/Time"]


def test_type_hash_is_the_installed_one():
    data = json.loads((Path(sys.prefix) / "share/sensor_msgs/msg/JointState.json").read_text())
    want = [h["hash_string"] for h in data["type_hashes"]
            if h["type_name"] == "sensor_msgs/msg/JointState"][0]
    assert interfaces.type_hash("sensor_msgs/JointState") == want
    assert want.startswith("RIHS01_")


def _imu():
    m = Imu()
    m.header.frame_id = "imu_link"
    m.orientation_covariance[4] = 0.25   # float64[9]: a fixed-size array
    return m


@pytest.mark.parametrize("msg", [_state(0), _state(1), _state(3), _marker(0), _marker(5),
                                 Clock(), _imu()], ids=lambda m: type(m).__name__)
def test_cdr_size_matches_an_independent_serialiser(msg):
    type_name = {"JointState": "sensor_msgs/msg/JointState", "Marker": "visualization_msgs/msg/Marker",
                 "Clock": "rosgraph_msgs/msg/Clock", "Imu": "sensor_msgs/msg/Imu"}[type(msg).__name__]
    raw = serialize_message(msg)
    exact = cdr_size(type_name, raw)
    assert exact <= len(raw)
    decoded = TYPESTORE.deserialize_cdr(raw[:exact], type_name)
    assert len(TYPESTORE.serialize_cdr(decoded, type_name)) == exact
    with pytest.raises(ValueError):
        cdr_size(type_name, raw[: exact - 1] if exact > 8 else raw[:3])


def test_roundtrip_rosbags_and_mcap(tmp_path):
    bag = tmp_path / "run"
    with BagWriter(bag, custom_data={"model_hash": "sha256:abc"}) as w:
        w.add_topic("/arm/segment_07/state", "sensor_msgs/msg/JointState", qos_profiles_yaml())
        w.add_topic("/arm/beam_marker", "visualization_msgs/Marker")
        for k in range(20):
            # alternate the two input forms: ready CDR bytes and message objects
            w.write("/arm/segment_07/state", serialize_message(_state(k)) if k % 2 else _state(k),
                    1_000 + k * 10_000_000)
            if k % 4 == 0:
                w.write("/arm/beam_marker", _marker(k), 2_000 + k * 10_000_000)
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run_0.mcap"]
    assert (bag / "metadata.yaml").stat().st_mode & 0o777 == 0o644
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 8 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == 25
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 1_000
    assert meta["duration"]["nanoseconds"] == 19 * 10_000_000  # last state - first state
    assert meta["custom_data"] == {"model_hash": "sha256:abc"}

    with Reader(bag) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        assert counts == {"/arm/segment_07/state": 20, "/arm/beam_marker": 5}
        states = []
        for conn, t, raw in r.messages():
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/arm/segment_07/state":
                states.append((t, msg))
            else:
                assert len(msg.points) == (t - 2_000) // 10_000_000
        for k, (t, msg) in enumerate(states):
            assert t == 1_000 + k * 10_000_000
            assert list(msg.position) == [0.001 * k] and list(msg.velocity) == [-0.5 * k]
            assert list(msg.effort) == ([] if k % 3 else [2.5])
            assert msg.header.stamp.nanosec == (k * 10_000_000) % 1_000_000_000
        qos = [c.ext.offered_qos_profiles for c in r.connections
               if c.topic == "/arm/segment_07/state"][0]
        assert qos[0].depth == 10

    topics = [(m.channel.topic, m.schema.name, m.ros_msg) for m in
              read_ros2_messages(str(bag / "run_0.mcap"))]
    assert len(topics) == 25
    assert {s for _, s, _ in topics} == {"sensor_msgs/msg/JointState", "visualization_msgs/msg/Marker"}
    assert [m.name for tp, _, m in topics if tp.endswith("state")][0] == ["segment_07"]


def test_bad_use_is_refused(tmp_path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "exists")
    with pytest.raises(ValueError):
        BagWriter(tmp_path / "b", storage="sqlite3")
    w = BagWriter(tmp_path / "c")
    with pytest.raises(LookupError):
        w.add_topic("/x", "no_such_pkg/msg/Nothing")
    with pytest.raises(ValueError):
        w.add_topic("relative", "std_msgs/msg/String")
    with pytest.raises(KeyError):
        w.write("/never_added", b"\x00\x01\x00\x00", 0)
    w.add_topic("/s", "std_msgs/msg/String")
    with pytest.raises(ValueError):
        w.write("/s", b"\x00\x01\x00\x00\x09\x00", 0)  # string length field cut short
    w.close()
    w.close()  # idempotent
    with pytest.raises(ValueError):
        w.write("/s", b"", 0)
    with Reader(tmp_path / "c") as r:  # an empty bag is still a valid bag
        assert r.message_count == 0


_WRITER_LOOP = textwrap.dedent("""
    import sys, time
    from rosio.writer import BagWriter
    from sensor_msgs.msg import JointState
    close = sys.argv[2] == "with"
    w = BagWriter(sys.argv[1])
    w.add_topic("/arm/segment_01/state", "sensor_msgs/msg/JointState")
    def loop():
        k = 0
        while True:
            m = JointState(); m.name = ["segment_01"]; m.position = [float(k)]
            w.write("/arm/segment_01/state", m, 1_000_000 * (k + 1))
            k += 1
            if k == 50:
                print("ready", flush=True)
            if not close and k == 200:
                sys.exit(0)   # leave without close(): the atexit hook finishes the bag
            time.sleep(0.001)
    if close:
        try:
            loop()
        except KeyboardInterrupt:
            pass
        finally:
            w.close()
    else:
        loop()
""")


@pytest.mark.parametrize("mode", ["with", "atexit"])
def test_interrupted_run_leaves_a_readable_bag(tmp_path, mode):
    bag = tmp_path / "interrupted"
    env = dict(os.environ, PYTHONPATH=child_pythonpath())
    proc = subprocess.Popen([sys.executable, "-c", _WRITER_LOOP, str(bag), mode],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == "ready"
        if mode == "with":
            time.sleep(0.2)
            proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:  # never leave the writer running after a failure
            proc.kill()
            proc.wait()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] >= 50
    if mode == "atexit":
        assert meta["message_count"] == 200
    with Reader(bag) as r:
        positions = [TYPESTORE.deserialize_cdr(raw, c.msgtype).position[0]
                     for c, _, raw in r.messages()]
    assert len(positions) == meta["message_count"]
    assert positions == [float(k) for k in range(len(positions))]
    assert not list(bag.glob("*.tmp"))


# -- bytes as they come off the wire -------------------------------------------------------------
_PUBLISHER = textwrap.dedent("""
    import rclpy
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node("bag_test_publisher")
    pub = node.create_publisher(JointState, "/bag_test/state", 10)
    k = [0]
    def tick():
        m = JointState(); m.name = ["segment_01"]; m.position = [float(k[0])]; k[0] += 1
        pub.publish(m)
    node.create_timer(0.01, tick)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
""")

_RECORDER = textwrap.dedent("""
    import sys, time
    import rclpy
    from sensor_msgs.msg import JointState
    from rosio.metadata import qos_profiles_yaml
    from rosio.writer import BagWriter
    rclpy.init()
    node = rclpy.create_node("bag_test_recorder")
    with BagWriter(sys.argv[1]) as bag:
        bag.add_topic("/bag_test/state", "sensor_msgs/msg/JointState", qos_profiles_yaml())
        got = []
        def on_raw(data):      # raw=True: the CDR bytes exactly as received
            got.append(len(data))
            bag.write("/bag_test/state", data, time.time_ns())
        node.create_subscription(JointState, "/bag_test/state", on_raw, 10, raw=True)
        t0 = time.monotonic()
        while len(got) < 20 and time.monotonic() - t0 < 60:
            rclpy.spin_once(node, timeout_sec=0.1)
    print(len(got), flush=True)
""")


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_raw_subscription_bytes_make_a_readable_bag(tmp_path, domain_id):
    sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "soft_arm"))
    from soft_arm.dds import client_env, write_profile
    profile = write_profile(tmp_path / "fastdds.xml", domain_id, 8)
    env = {**os.environ, **client_env(profile, domain_id), "PYTHONPATH": child_pythonpath()}
    pub = subprocess.Popen([sys.executable, "-c", _PUBLISHER], env=env)
    try:
        rec = subprocess.run([sys.executable, "-c", _RECORDER, str(tmp_path / "wire")], env=env,
                             capture_output=True, text=True, timeout=90)
    finally:
        pub.send_signal(signal.SIGINT)
        pub.wait(timeout=20)
    assert rec.returncode == 0 and rec.stdout.strip() == "20", rec.stderr
    with Reader(tmp_path / "wire") as r:
        positions = [TYPESTORE.deserialize_cdr(raw, c.msgtype).position[0]
                     for c, _, raw in r.messages()]
    assert len(positions) == 20
    # in publication order (keep-last-10 may drop some under load, never reorder or corrupt)
    assert all(b > a for a, b in zip(positions, positions[1:]))
    assert all(p == int(p) for p in positions)


# -- interruptions and recovery ------------------------------------------------------------------
# A sensor_msgs/JointState as CDR (little endian) with name ["segment_01"] and position [k], built by
# hand so that the writer subprocesses below start without rclpy or a type store: stamp 0,
# frame_id "", one name, one position at raw offset 44, no velocity or effort; 60 bytes in all.
_JS_CDR = textwrap.dedent("""
    import struct
    def js_cdr(k):
        return (b"\\x00\\x01\\x00\\x00" + struct.pack("<iII", 0, 0, 1) + b"\\x00\\x00\\x00\\x00"
                + struct.pack("<II", 1, 11) + b"segment_01\\x00\\x00" + struct.pack("<I", 1)
                + struct.pack("<d", float(k)) + struct.pack("<II", 0, 0))
""")
_scope: dict = {}
exec(_JS_CDR, _scope)
_js_cdr = _scope["js_cdr"]


def _bag_positions(bag):
    """(positions in the bag in log-time order, metadata.yaml's count, rosbags' count from the summary)."""
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    with Reader(bag) as r:
        positions = [struct.unpack_from("<d", raw, 44)[0] for _, _, raw in r.messages()]
        count = r.message_count
    return positions, meta["message_count"], count


def _check_mcap_file(path):
    """Every record of the file parses and every chunk's CRC holds (the mcap package's own reader)."""
    from mcap.stream_reader import StreamReader
    with open(path, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    assert type(records[-1]).__name__ == "Footer"


def test_hand_built_cdr_is_a_joint_state():
    raw = _js_cdr(7)
    assert cdr_size("sensor_msgs/msg/JointState", raw) == len(raw) == 60
    msg = TYPESTORE.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
    assert list(msg.name) == ["segment_01"] and list(msg.position) == [7.0]
    assert struct.unpack_from("<d", raw, 44)[0] == 7.0


_INTERRUPTED_WRITER = _JS_CDR + textwrap.dedent("""
    import json, os, signal, sys
    from rosio.writer import BagWriter
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))   # SIGTERM as an exception, like SIGINT
    # The accepted count, readable even after a SIGKILL: one pwrite after each write() returned (a
    # system call, so the file holds it the moment it returns; a counter in an mmap of this file
    # once read 0 after a SIGKILL beside a bag of 2942 messages).
    accepted = os.open(sys.argv[1], os.O_WRONLY)
    for spec in json.loads(sys.argv[2]):
        sys.stdin.readline()   # the go-ahead: the test has checked the previous bag
        w = BagWriter(spec["path"], chunk_size=spec["chunk_size"], compression=spec["compression"])
        w.add_topic("/arm/segment_01/state", "sensor_msgs/msg/JointState")
        k = 0
        try:
            while True:        # busy, so that the signal lands inside write() most of the time
                w.write("/arm/segment_01/state", js_cdr(k), 1000 * (k + 1))
                k += 1
                os.pwrite(accepted, struct.pack("<Q", k), 0)
                if k == 1:
                    print("ready", flush=True)
        except (KeyboardInterrupt, SystemExit):
            pass
        finally:
            w.close()
        print("closed", k, flush=True)
""")


@pytest.mark.parametrize("compression,module", [("zstd", "zstandard"), ("lz4", "lz4.frame")])
def test_a_writer_loads_its_compression_when_it_starts(tmp_path, compression, module):
    """No import inside a write: a stop signal landing in a module's code while it is imported
    surfaced as a RuntimeError of the import machinery, not as the interrupt that closes the bag
    (the interrupted-writer test below met it once in a zstd bag's first chunk)."""
    code = (f"import sys\nfrom rosio.writer import BagWriter\nassert {module!r} not in sys.modules\n"
            f"w = BagWriter({str(tmp_path / 'b')!r}, compression={compression!r})\n"
            f"print({module!r} in sys.modules)\nw.close()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=child_pythonpath()))
    assert (r.returncode, r.stdout.strip()) == (0, "True"), r.stderr


@pytest.mark.timeout(120)
def test_writer_interrupted_48_times_keeps_exactly_the_accepted_messages(tmp_path):
    """48 interrupts of busy writers in 8 subprocesses: 40 SIGINT or SIGTERM, 8 SIGKILL.

    Each process writes up to 6 bags one after the other (random chunk size and compression) and
    gets one signal per bag at a random moment. After SIGINT or SIGTERM the bag is closed within
    the spawner's grace period (5 s) and holds every message whose write() returned, in order,
    plus at most the one whose write() the signal cut short after its commit; metadata.yaml, the
    MCAP summary and the messages agree, and every chunk passes its CRC. The sixth bag of each
    process is SIGKILLed instead: it has no metadata.yaml, and after reindex it is readable and
    holds the accepted messages but for at most one chunk's worth.
    """
    import random
    from rosio.reindex import reindex
    rng = random.Random(20261215)
    env = dict(os.environ, PYTHONPATH=child_pythonpath())
    record = 9 + 22 + 60      # bytes of one message record in a chunk
    graceful = killed = 0
    for proc_no in range(8):
        counter = tmp_path / f"accepted_{proc_no}"
        counter.write_bytes(bytes(8))
        specs = [{"path": str(tmp_path / f"p{proc_no}_b{b}"), "chunk_size": rng.choice([600, 4096, 65536]),
                  "compression": rng.choice(["zstd", "lz4", "none"])} for b in range(6)]
        proc = subprocess.Popen([sys.executable, "-c", _INTERRUPTED_WRITER, str(counter), json.dumps(specs)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        try:
            for b, spec in enumerate(specs):
                proc.stdin.write("go\n")
                proc.stdin.flush()
                assert proc.stdout.readline().strip() == "ready"
                assert struct.unpack("<Q", counter.read_bytes())[0] >= 1, "the writer's count is not in its file"
                time.sleep(rng.uniform(0.0, 0.08))
                bag = Path(spec["path"])
                mcap_file = bag / f"{bag.name}_0.mcap"
                if b == 5:
                    proc.kill()
                    proc.wait(timeout=20)
                    accepted = struct.unpack("<Q", counter.read_bytes())[0]
                    assert not (bag / "metadata.yaml").exists()
                    res = reindex(bag)
                    positions, meta_count, count = _bag_positions(bag)
                    assert meta_count == count == len(positions) == res.messages
                    assert positions == [float(k) for k in range(len(positions))]
                    # every complete chunk was handed to the OS: only the chunk in progress is lost
                    assert accepted - spec["chunk_size"] // record - 1 <= len(positions) <= accepted + 1
                    _check_mcap_file(mcap_file)
                    killed += 1
                    break
                sig = rng.choice([signal.SIGINT, signal.SIGTERM])
                t0 = time.monotonic()
                proc.send_signal(sig)
                line = proc.stdout.readline().split()
                took = time.monotonic() - t0
                assert line[:1] == ["closed"], line
                accepted = int(line[1])
                assert took < 5.0, f"bag closed {took:.1f} s after the signal"
                positions, meta_count, count = _bag_positions(bag)
                assert meta_count == count == len(positions)
                # every write() that returned is in, and at most one more (committed, then cut short)
                assert accepted <= len(positions) <= accepted + 1, (accepted, len(positions), sig)
                assert positions == [float(k) for k in range(len(positions))]
                assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", mcap_file.name]
                _check_mcap_file(mcap_file)
                graceful += 1
        finally:
            if proc.poll() is None:   # never leave a writer running after a failure
                proc.kill()
                proc.wait()
    assert (graceful, killed) == (40, 8)


# The writer's functions that change its state or its files, (module file, name); an exception
# inside any other function (pure helpers, library code) is, for the writer, the same as one at its call.
_STATEFUL = {(writer_module.__file__, "write"), (writer_module.__file__, "_write_chunk"),
             (writer_module.__file__, "close"), (metadata_module.__file__, "write_metadata_yaml"),
             (atomic_module.__file__, "atomic_file")}     # metadata.yaml's temp file and rename


def _traced(fn, n, entered=None):
    """Run fn() with a KeyboardInterrupt raised at the n-th bytecode run in a _STATEFUL function.

    Returns (whether it was raised, bytecodes seen); adds the _STATEFUL functions run to ``entered``.
    """
    seen = [0]

    def tracer(frame, event, arg):
        where = (frame.f_code.co_filename, frame.f_code.co_name)
        if where not in _STATEFUL:
            return None
        if entered is not None:
            entered.add(where)
        frame.f_trace_opcodes = True
        if event == "opcode":
            seen[0] += 1
            if seen[0] == n:
                raise KeyboardInterrupt   # sys.settrace then removes the tracer
        return tracer
    sys.settrace(tracer)
    try:
        fn()
    except KeyboardInterrupt:
        return True, seen[0]
    finally:
        sys.settrace(None)
    return False, seen[0]


def _quick_positions(bag):
    """(positions, metadata.yaml count, summary count) with the mcap package's reader."""
    from mcap.reader import make_reader
    meta = yaml.load((bag / "metadata.yaml").read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    with open(bag / f"{bag.name}_0.mcap", "rb") as f:
        r = make_reader(f)
        count = r.get_summary().statistics.message_count
        positions = [struct.unpack_from("<d", m.data, 44)[0] for _, _, m in r.iter_messages()]
    return positions, meta["rosbag2_bagfile_information"]["message_count"], count


@pytest.mark.timeout(300)
def test_an_exception_at_any_bytecode_of_write_or_close_leaves_a_consistent_bag(tmp_path, monkeypatch):
    """KeyboardInterrupt at each bytecode of a write() that writes a chunk, and of close().

    write(): the caller catches it, writes one more message and closes; the bag holds the
    messages before the interrupted one, that one or not, and the last. close(): a second
    close() (as the atexit hook would call) completes the bag with every message. Each bag is
    read with the mcap package's reader and checked against metadata.yaml and the summary; every
    tenth also with rosbags and the CRC-validating stream reader.
    """
    # metadata.yaml's fsync is what makes close() slow on a busy disk; durability is not what
    # this test checks
    monkeypatch.setattr(atomic_module.os, "fsync", lambda fd: None)
    record = 9 + 22 + 60
    outcomes = Counter()
    entered = set()
    for phase in ("write", "close"):
        n = 0
        while True:
            n += 1
            bag = tmp_path / f"{phase}_{n}"
            w = BagWriter(bag, chunk_size=2 * record)
            w.add_topic("/arm/segment_01/state", "sensor_msgs/msg/JointState")
            for k in range(4):      # chunks at the first and third; the fifth writes the next
                w.write("/arm/segment_01/state", _js_cdr(k), 1000 * (k + 1))
            chunks = len(w._chunks)
            if phase == "write":
                hit, _ = _traced(lambda: w.write("/arm/segment_01/state", _js_cdr(4), 5000), n, entered)
                if n == 1:
                    assert len(w._chunks) == chunks   # interrupted at once: nothing written
                if hit:             # the caller catches the interrupt and goes on
                    w.write("/arm/segment_01/state", _js_cdr(5), 6000)
                else:
                    assert len(w._chunks) == chunks + 1   # the traced write wrote a chunk
                w.close()
            else:
                hit, _ = _traced(w.close, n, entered)
                w.close()
            check = _bag_positions if n % 10 == 0 else _quick_positions
            positions, meta_count, count = check(bag)
            assert meta_count == count == len(positions), (phase, n)
            if phase == "write" and hit:
                assert positions in ([0.0, 1.0, 2.0, 3.0, 5.0], [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]), n
            else:
                assert positions == [float(k) for k in range(5 if phase == "write" else 4)], (phase, n)
            if n % 10 == 0:
                _check_mcap_file(bag / f"{bag.name}_0.mcap")
            outcomes[phase, hit] += 1
            if not hit:     # n passed the last bytecode: every one has been tried
                break
    assert outcomes["write", True] > 100 and outcomes["close", True] > 100, outcomes
    assert entered == _STATEFUL, entered   # every stateful function was reached by the tracer
    print(dict(outcomes))


def test_an_interrupted_constructor_leaves_no_bag_directory(tmp_path, monkeypatch):
    def interrupted(rec):
        raise KeyboardInterrupt
    monkeypatch.setattr(writer_module, "record_bytes", interrupted)   # while the header is being written
    with pytest.raises(KeyboardInterrupt):
        BagWriter(tmp_path / "b")
    assert not (tmp_path / "b").exists()


def _bag_with_chunks(path, n=400, chunk_size=2000, **kw):
    w = BagWriter(path, chunk_size=chunk_size, **kw)
    w.add_topic("/arm/segment_01/state", "sensor_msgs/msg/JointState", qos_profiles_yaml())
    for k in range(n):
        w.write("/arm/segment_01/state", _js_cdr(k), 1000 * (k + 1))
    return w


def test_reindex_keeps_every_complete_chunk_of_a_cut_file(tmp_path):
    """A file cut anywhere in its data section (or cut and padded with zeros, as a torn write
    can leave it) is rewritten with exactly the messages of the chunks that end before the cut."""
    import random
    from mcap.reader import make_reader
    from rosio.reindex import reindex
    w = _bag_with_chunks(tmp_path / "full", custom_data={"model_hash": "sha256:abc"})
    w.close()
    data = (tmp_path / "full" / "full_0.mcap").read_bytes()
    with open(tmp_path / "full" / "full_0.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    ends = sorted((c.chunk_start_offset + c.chunk_length, c.message_end_time) for c in summary.chunk_indexes)
    data_end = summary.chunk_indexes[-1].chunk_start_offset + summary.chunk_indexes[-1].chunk_length
    rng = random.Random(3)
    cuts = sorted({e for e, _ in ends} | {e + 1 for e, _ in ends} | {e - 1 for e, _ in ends}
                  | {rng.randrange(60, data_end) for _ in range(20)})
    for i, cut in enumerate(cuts):
        bag = tmp_path / f"cut{i}"
        bag.mkdir()
        tail = bytes(rng.choice([0, 4096])) if i % 2 else b""
        (bag / "cut_0.mcap").write_bytes(data[:cut] + tail)
        res = reindex(bag)
        # the messages of every chunk that ends at or before the cut (log time k + 1 us)
        want = max([t for e, t in ends if e <= cut], default=0) // 1000
        positions, meta_count, count = _bag_positions(bag)
        assert positions == [float(k) for k in range(want)], (cut, len(positions), want)
        assert meta_count == count == res.messages == want and not res.complete
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["custom_data"] == {"model_hash": "sha256:abc"}      # from the file itself
        if want:   # the topic's channel record travels in the first chunk
            topic = meta["topics_with_message_count"][0]["topic_metadata"]
            assert topic["offered_qos_profiles"] == qos_profiles_yaml()
            assert topic["type"] == "sensor_msgs/msg/JointState"
        _check_mcap_file(bag / "cut_0.mcap")
        assert sorted(p.name for p in bag.iterdir()) == ["cut_0.mcap", "metadata.yaml"]


def test_reindex_command_on_a_killed_and_on_a_complete_bag(tmp_path):
    """``python -m rosio.bag reindex``: a writer's file as a SIGKILL leaves it is recovered, a
    complete bag keeps every message, and a directory without a bag exits 2 with one line."""
    import shutil
    w = _bag_with_chunks(tmp_path / "live", n=300)
    shutil.copytree(tmp_path / "live", tmp_path / "killed")    # what the OS holds at a SIGKILL
    w.close()
    env = dict(os.environ, PYTHONPATH=child_pythonpath())
    cmd = [sys.executable, "-m", "rosio.bag", "reindex"]
    r = subprocess.run(cmd + [str(tmp_path / "killed")], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    positions, meta_count, _ = _bag_positions(tmp_path / "killed")
    assert 0 < len(positions) < 300 and positions == [float(k) for k in range(len(positions))]
    assert f"{len(positions)} messages in" in r.stdout and "incomplete chunk" in r.stdout

    before = _bag_positions(tmp_path / "live")
    r = subprocess.run(cmd + [str(tmp_path / "live")], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "complete" in r.stdout, r.stderr
    assert _bag_positions(tmp_path / "live") == before and len(before[0]) == 300
    _check_mcap_file(tmp_path / "live" / "live_0.mcap")

    (tmp_path / "empty").mkdir()
    for bad in (tmp_path / "empty", tmp_path / "missing"):
        r = subprocess.run(cmd + [str(bad)], capture_output=True, text=True, env=env)
        assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, r.stderr
    (tmp_path / "empty" / "x_0.mcap").write_bytes(b"not an mcap file")
    r = subprocess.run(cmd + [str(tmp_path / "empty")], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr
