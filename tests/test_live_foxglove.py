"""The Foxglove bridge against a spawned arm, seen by an independent client.

The client is a plain WebSocket client (``websockets``, subprotocol ``foxglove.sdk.v1``) that
speaks the protocol's JSON and binary frames itself; CDR payloads are decoded with ``rosbags``
and schemas compared with the bag's MCAP records, so none of the project's code judges the
project's output. One lockstep arm (N = 4) serves the whole module; the last test
stops it and compares what the client received with what the bag holds.
"""

import asyncio
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from graph_fixtures import node_env, spawned_arm  # noqa: E402

websockets = pytest.importorskip("websockets")

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

N = 4
SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA, OP_TIME, OP_SERVICE_RESPONSE = 1, 2, 3
OP_CLIENT_SERVICE_CALL = 2
RECEIVED = {}           # topic -> list of CDR payloads the client got (compared with the bag at the end)


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


class Client:
    """A minimal Foxglove WebSocket client (the protocol's own frames, nothing of the project)."""

    def __init__(self, ws):
        self.ws = ws
        self.info = None
        self.channels = {}     # topic -> advertised channel
        self.services = {}     # name -> advertised service
        self.texts = []        # every JSON message after the handshake
        self.data = {}         # subscription id -> [(log_time, payload)]
        self.responses = {}    # call id -> (encoding, payload)
        self.times = []

    @classmethod
    async def connect(cls, url):
        ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10)
        c = cls(ws)
        await c.pump(until=lambda: c.info is not None and c.channels and c.services, timeout=10)
        await c.pump(timeout=0.3)   # the server may advertise in several messages
        return c

    def _on(self, m):
        if isinstance(m, str):
            msg = json.loads(m)
            op = msg.get("op")
            if op == "serverInfo":
                self.info = msg
            elif op == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
            elif op == "unadvertise":
                gone = set(msg["channelIds"])
                self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}
                self.texts.append(msg)
            elif op == "advertiseServices":
                for s in msg["services"]:
                    self.services[s["name"]] = s
            else:
                self.texts.append(msg)
            return
        op = m[0]
        if op == OP_MESSAGE_DATA:
            sid, t = struct.unpack_from("<IQ", m, 1)
            self.data.setdefault(sid, []).append((t, bytes(m[13:])))
        elif op == OP_TIME:
            self.times.append(struct.unpack_from("<Q", m, 1)[0])
        elif op == OP_SERVICE_RESPONSE:
            _, call, elen = struct.unpack_from("<III", m, 1)
            enc = bytes(m[13:13 + elen]).decode()
            self.responses[call] = (enc, bytes(m[13 + elen:]))

    async def pump(self, until=None, timeout=5.0):
        """Receive until ``until()`` holds (True) or ``timeout`` passes (False)."""
        end = time.monotonic() + timeout
        while until is None or not until():
            left = end - time.monotonic()
            if left <= 0:
                return until is None
            try:
                self._on(await asyncio.wait_for(self.ws.recv(), left))
            except asyncio.TimeoutError:
                return until is None
        return True

    async def subscribe(self, topics, first_id=0):
        subs = {first_id + k: t for k, t in enumerate(topics)}
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": self.channels[t]["id"]} for sid, t in subs.items()]}))
        return subs

    async def unsubscribe(self, ids):
        await self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(ids)}))

    async def call(self, name, call_id, payload, encoding="cdr"):
        sid = self.services[name]["id"]
        enc = encoding.encode()
        await self.ws.send(struct.pack("<BIII", OP_CLIENT_SERVICE_CALL, sid, call_id, len(enc)) + enc + payload)

    async def close(self):
        await self.ws.close()


def run(coro):
    return asyncio.run(coro)


@pytest.fixture(scope="module")
def arm():
    with spawned_arm(n=N, mode="lockstep", duration=0,
                     extra_args=("--foxglove", "127.0.0.1:0", "--no-plot")) as handle:
        assert handle.proc.poll() is None, handle.output()
        t0 = time.monotonic()
        while not (handle.out_dir / "foxglove.json").exists():
            assert time.monotonic() - t0 < 30, "the bridge never wrote its port file"
            time.sleep(0.1)
        handle.url = json.loads((handle.out_dir / "foxglove.json").read_text())["url"]
        yield handle


def _bridge_subscriptions(arm):
    """The bridge node's ROS subscriptions, as ``ros2 node info`` (a separate process) sees them."""
    env = {**node_env(), **arm.env, "ROS2LITE_NO_DELEGATE": "1"}
    r = subprocess.run([sys.executable, "-m", "ros2lite", "node", "info", "/arm/foxglove_bridge", "--no-daemon"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    block = r.stdout.split("  Subscribers:")[1].split("  Publishers:")[0]
    return sorted(line.strip().split(":")[0] for line in block.splitlines() if line.strip())


def test_handshake_advertises_every_arm_topic_with_ros2msg_schemas(arm):
    """serverInfo names the capabilities; every arm topic is a cdr channel with its ros2msg schema."""
    async def go():
        c = await Client.connect(arm.url)
        await c.close()
        return c
    c = run(go())
    assert c.info["op"] == "serverInfo"
    assert {"services", "time"} <= set(c.info["capabilities"])
    expected = {"/arm/joint_states": "sensor_msgs/msg/JointState",
                "/clock": "rosgraph_msgs/msg/Clock", "/arm/beam_marker": "visualization_msgs/msg/Marker",
                "/arm/applied_commands": "sensor_msgs/msg/JointState",
                "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
    for i in range(1, N + 1):
        for kind in ("sensor", "state", "command"):
            expected[f"/arm/segment_{i:02d}/{kind}"] = "sensor_msgs/msg/JointState"
    for topic, type_name in expected.items():
        ch = c.channels[topic]
        assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == ("cdr", "ros2msg", type_name), ch
    js = c.channels["/arm/segment_01/state"]["schema"]
    assert "\n" + "=" * 80 + "\nMSG: std_msgs/msg/Header\n" in js and "MSG: builtin_interfaces/msg/Time" in js
    assert js.startswith("# This is a message that holds data to describe the state of a set of torque controlled")
    scene, status = c.channels["/arm/scene"], c.channels["/arm/status"]
    assert ((scene["encoding"], scene["schemaName"], scene["schemaEncoding"])
            == ("json", "foxglove.SceneUpdate", "jsonschema"))
    assert (status["encoding"], status["schemaName"]) == ("json", "softarm.Status")
    assert set(c.services) == {"/arm/beam_simulator/kick", "/arm/beam_simulator/reset"}
    assert c.services["/arm/beam_simulator/kick"]["type"] == "std_srvs/srv/Trigger"


def test_client_without_the_subprotocol_gets_http_400(arm):
    """A WebSocket client that does not ask for foxglove.sdk.v1 is refused with HTTP 400."""
    async def go():
        with pytest.raises(websockets.exceptions.InvalidStatus) as e:
            await websockets.connect(arm.url, open_timeout=10)
        return e.value.response.status_code
    assert run(go()) == 400


def test_no_ros_subscription_while_nobody_watches_then_on_demand(arm):
    """The bridge holds no ROS subscription without a client; the scene brings the marker and the
    commands applied with it (two topics at the marker's rate, not the N command topics)."""
    assert _bridge_subscriptions(arm) == []

    async def go():
        c = await Client.connect(arm.url)
        await c.subscribe(["/arm/scene"])
        await c.pump(until=lambda: c.data.get(0), timeout=20)
        subs = await asyncio.to_thread(_bridge_subscriptions, arm)
        await c.close()
        return c, subs
    c, subs = run(go())
    assert subs == sorted(["/arm/beam_marker", "/arm/applied_commands", "/clock"])
    scene = json.loads(c.data[0][-1][1])
    ent = scene["entities"][0]
    assert ent["frame_id"] == "arm_base" and len(ent["lines"]) == N
    xs = [ln["points"][1]["x"] for ln in ent["lines"]]
    assert xs == sorted(xs) and xs[-1] == pytest.approx(1.0, rel=0.2)   # a chain of N segments, in metres
    assert all(ln["points"][0] == prev["points"][1] for prev, ln in zip(ent["lines"], ent["lines"][1:]))


def test_state_payload_decodes_with_rosbags_and_client_reconnects(arm):
    """Subscribed state messages decode with rosbags; after a disconnect a new client gets data again."""
    topics = sorted(t for t in ["/arm/joint_states", "/clock", "/arm/beam_marker", "/diagnostics", "/arm/scene",
                                "/arm/status"]
                    + [f"/arm/segment_{i:02d}/{k}" for i in range(1, N + 1) for k in ("sensor", "state", "command")])

    async def session(seconds):
        c = await Client.connect(arm.url)
        subs = await c.subscribe(topics)
        await c.pump(timeout=seconds)
        await c.close()
        return c, subs
    ts = _typestore()
    for attempt in range(2):
        c, subs = run(session(4.0))
        got = {subs[sid]: [p for _, p in v] for sid, v in c.data.items()}
        state = got.get("/arm/segment_02/state", [])
        assert len(state) >= 5, f"session {attempt}: {sorted(got)}"
        m = ts.deserialize_cdr(state[-1], "sensor_msgs/msg/JointState")
        assert list(m.name) == ["segment_02"] and len(m.position) == 1 and len(m.velocity) == 1
        joints = got.get("/arm/joint_states", [])
        assert len(joints) >= 5, f"session {attempt}: {sorted(got)}"
        js = ts.deserialize_cdr(joints[-1], "sensor_msgs/msg/JointState")
        assert list(js.name) == [f"segment_{i:02d}" for i in range(1, N + 1)] and len(js.effort) == N
        for k in ("/arm/joint_states", "/arm/segment_02/state", "/arm/segment_04/command", "/clock"):
            RECEIVED.setdefault(k, []).extend(got.get(k, []))
        assert c.times, "no server time (sim time from /clock)"
        status = json.loads(got["/arm/status"][-1])
        assert status["format_version"] == 1 and status["n_segments"] == N and status["step"] > 0
        assert status["dead_segments"] == []


def test_diagnostics_channel_carries_the_segments_statuses(arm):
    """/diagnostics is advertised with its schema and its payloads (the segments' statuses, with
    their mode) decode with rosbags."""
    async def go():
        c = await Client.connect(arm.url)
        await c.subscribe(["/diagnostics"])
        ok = await c.pump(until=lambda: len(c.data.get(0, [])) >= N, timeout=20)
        await c.close()
        return ok, c
    ok, c = run(go())
    assert ok, c.texts
    ch = c.channels["/diagnostics"]
    assert ch["encoding"] == "cdr" and ch["schemaName"] == "diagnostic_msgs/msg/DiagnosticArray"
    ts = _typestore()
    seen = {}
    for _, payload in c.data[0]:
        m = ts.deserialize_cdr(payload, "diagnostic_msgs/msg/DiagnosticArray")
        for st in m.status:
            seen[st.hardware_id] = {kv.key: kv.value for kv in st.values}
    assert len(seen) >= 2 and all(v["mode"] == "nominal" for v in seen.values()), seen


def test_subscription_to_a_topic_that_left_the_graph(arm):
    """A topic whose publisher has gone: its channel is unadvertised, a late subscription gets a status."""
    script = textwrap.dedent("""
        import rclpy, sys
        from std_msgs.msg import String
        rclpy.init()
        n = rclpy.create_node("extra_publisher")
        p = n.create_publisher(String, "/extra/chatter", 10)
        n.create_timer(0.1, lambda: p.publish(String(data="hello")))
        print("up", flush=True)
        try:
            rclpy.spin(n)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            pass
    """)
    pub = subprocess.Popen([sys.executable, "-c", script], env={**node_env(), **arm.env}, stdout=subprocess.PIPE,
                           text=True, start_new_session=True)
    try:
        async def go():
            c = await Client.connect(arm.url)
            assert await c.pump(until=lambda: "/extra/chatter" in c.channels, timeout=30), sorted(c.channels)
            cid = c.channels["/extra/chatter"]["id"]
            assert c.channels["/extra/chatter"]["schemaName"] == "std_msgs/msg/String"
            pub.send_signal(signal.SIGINT)
            await asyncio.to_thread(pub.wait, 20)
            gone = await c.pump(until=lambda: "/extra/chatter" not in c.channels, timeout=30)
            await c.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": cid}]}))
            answered = await c.pump(until=lambda: any(t.get("op") == "status" for t in c.texts), timeout=10)
            await c.subscribe(["/clock"], first_id=8)
            alive = await c.pump(until=lambda: c.data.get(8), timeout=10)
            await c.close()
            return gone, answered, alive, c
        gone, answered, alive, c = run(go())
    finally:
        if pub.poll() is None:
            pub.kill()
            pub.wait()
    assert gone, "the channel of a topic that left the graph is still advertised"
    assert answered, c.texts
    assert alive, "the bridge stopped serving after the stale subscription"


def test_services_kick_bad_payload_and_a_client_that_leaves_mid_call(arm):
    """kick answers success over CDR; a bad payload or encoding is a serviceCallFailure; a leaver crashes nothing."""
    from rosbags.typesys import get_types_from_msg
    ts = _typestore()

    async def schemas():
        c = await Client.connect(arm.url)
        await c.close()
        return c.services["/arm/beam_simulator/kick"]
    svc = run(schemas())
    # The types come from the advertised schemas; an empty request is ROS 2's one-byte placeholder struct.
    req_text = svc["request"]["schema"] or "uint8 structure_needs_at_least_one_member"
    ts.register(get_types_from_msg(req_text, "std_srvs/msg/Trigger_Request"))
    ts.register(get_types_from_msg(svc["response"]["schema"], "std_srvs/msg/Trigger_Response"))
    req = ts.serialize_cdr(ts.types["std_srvs/msg/Trigger_Request"](structure_needs_at_least_one_member=0),
                           "std_srvs/msg/Trigger_Request")

    async def go():
        c = await Client.connect(arm.url)
        await c.call("/arm/beam_simulator/kick", 1, bytes(req))
        await c.call("/arm/beam_simulator/kick", 2, b"bad")
        await c.call("/arm/beam_simulator/reset", 3, b"{}", encoding="json")
        await c.pump(until=lambda: 1 in c.responses
                     and len([t for t in c.texts if t.get("op") == "serviceCallFailure"]) >= 2,
                     timeout=15)
        await c.close()
        leaver = await Client.connect(arm.url)
        await leaver.call("/arm/beam_simulator/kick", 4, bytes(req))
        await leaver.ws.close()           # gone before the answer can arrive
        again = await Client.connect(arm.url)
        await again.call("/arm/beam_simulator/reset", 5, bytes(req))
        await again.pump(until=lambda: 5 in again.responses, timeout=15)
        await again.close()
        return c, again
    c, again = run(go())
    enc, payload = c.responses[1]
    assert enc == "cdr"
    resp = ts.deserialize_cdr(payload, "std_srvs/msg/Trigger_Response")
    assert resp.success and "kick" in resp.message
    failures = {t["callId"]: t["message"] for t in c.texts if t.get("op") == "serviceCallFailure"}
    assert "not a CDR" in failures[2]
    assert "encoding" in failures[3].lower()
    resp = ts.deserialize_cdr(again.responses[5][1], "std_srvs/msg/Trigger_Response")
    assert resp.success and "reset" in resp.message
    assert arm.proc.poll() is None


def test_layout_names_only_topics_and_paths_that_exist(arm):
    """Every topic and message path of the shipped layout (and of the N = 4 one) resolves."""
    from arm.foxglove_layout import layout
    assert json.loads((ROOT / "docs" / "foxglove_layout.json").read_text()) == layout(40), \
        "docs/foxglove_layout.json is not what scripts/foxglove_layout.py writes"

    async def go():
        c = await Client.connect(arm.url)
        await c.close()
        return c
    live = run(go()).channels
    lay = layout(N)
    paths, topics = [], set()
    for pid, cfg in lay["configById"].items():
        for s in cfg.get("paths", []):
            paths.append(s["value"])
        if "topicPath" in cfg:
            paths.append(cfg["topicPath"])
        topics.update(cfg.get("topics", {}))
    for p in paths:
        topics.add(_split_path(p)[0])
    assert topics <= set(live), topics - set(live)
    for p in paths:
        topic, fields = _split_path(p)
        ch = live[topic]
        if ch["schemaEncoding"] == "ros2msg":
            _resolve_ros2msg(ch["schema"], fields)
        else:
            _resolve_json(json.loads(ch["schema"]), fields)
    RECEIVED["layout_paths"] = paths
    RECEIVED["layout_topics"] = sorted(topics)


def _split_path(path):
    """``/a/b.position[0]`` -> ("/a/b", ["position", 0])."""
    topic, _, rest = path.partition(".")
    fields = []
    for part in filter(None, rest.split(".")):
        name, _, idx = part.partition("[")
        fields.append(name)
        if idx:
            fields.append(int(idx.rstrip("]")))
    return topic, fields


def _resolve_ros2msg(schema, fields):
    """Walk ``fields`` through a ros2msg schema text (own parser of the MSG: sections)."""
    sections = schema.split("=" * 80 + "\n")
    types = {"": sections[0]}
    for sec in sections[1:]:
        head, _, body = sec.partition("\n")
        types[head.removeprefix("MSG: ").strip()] = body
    current, array = "", False
    for f in fields:
        if isinstance(f, int):
            assert array, f"index {f} on a non-array"
            array = False
            continue
        table = {}
        for line in types[current].splitlines():
            line = line.split("#")[0].strip()
            if line and "=" not in line.split()[1 if len(line.split()) > 1 else 0]:
                t, name = line.split()[:2]
                table[name] = t
        assert f in table, f"field {f!r} not in {current or 'the top type'}: {sorted(table)}"
        t = table[f]
        array = t.endswith("]")
        base = t.split("[")[0]
        if "/" in base:
            pkg, _, name = base.partition("/")
            base = f"{pkg}/msg/{name}" if "/msg/" not in base else base
            assert base in types, base
            current = base


def _resolve_json(schema, fields):
    node = schema
    for f in fields:
        if isinstance(f, int):
            node = node["items"]
        else:
            assert f in node.get("properties", {}), f
            node = node["properties"][f]


def test_run_stays_exact_and_the_bag_holds_what_the_client_received(arm):
    """After the watched run: lockstep exact, exit 0, and every received state/command equals the bag's."""
    rc = arm.stop(60)
    out, err = arm.output()
    assert rc == 0, err[-2000:]
    s = arm.summary()
    assert s["status"] == "completed" or s["status"].startswith("interrupted"), s
    assert s["rel_dev_offline"] <= 1e-9
    log = (arm.out_dir / "logs" / "foxglove_bridge.log").read_text()
    assert "Traceback" not in log, log[-3000:]
    from rosbags.rosbag2 import Reader
    ts = _typestore()
    bag = {}
    schemas = {}
    with Reader(arm.out_dir / "bag") as r:
        for conn in r.connections:
            schemas[conn.topic] = conn.msgtype
        assert "/arm/segment_02/state" not in schemas     # the default bag: the aggregate, not the segments
        want = [c for c in r.connections if c.topic == "/arm/joint_states"]
        for conn, t, raw in r.messages(connections=want):
            m = ts.deserialize_cdr(raw, conn.msgtype)
            bag[(m.header.stamp.sec, m.header.stamp.nanosec)] = m
    assert bag
    last = max(bag)
    # The recorder counts what it lost (step gaps of /arm/joint_states): a step may be absent from
    # the bag only as one it counted.
    rec_file = arm.out_dir / "recorder.json"
    rec = json.loads(rec_file.read_text()) if rec_file.exists() else {}
    gaps = int((rec.get("gaps") or {}).get("/arm/joint_states", 0))
    ns = sorted(sec * 1_000_000_000 + nsec for sec, nsec in bag)
    dt_ns = min(b - a for a, b in zip(ns, ns[1:]))     # stamps are k dt_ns, one per step
    missing = 0

    def in_bag(key):
        nonlocal missing
        if key > last:
            return None   # sent while the graph stopped: after the bag's last step
        if key not in bag:
            missing += 1
            assert missing <= gaps, (key, gaps)
            return None
        return bag[key]
    # The whole arm per step, as the client received it, equals the bag's, sample by sample.
    got = RECEIVED.get("/arm/joint_states", [])
    assert got
    for raw in got:
        m = ts.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        b = in_bag((m.header.stamp.sec, m.header.stamp.nanosec))
        if b is not None:
            assert np.array_equal(m.position, b.position) and np.array_equal(m.velocity, b.velocity)
            assert np.array_equal(m.effort, b.effort, equal_nan=True)
    # The bridge's per-segment channels agree with the aggregate in the bag: segment 2's state at
    # t_k is w_2, w_dot_2 of step k; segment 4's command stamped t_k is the u_4 applied over
    # [t_k, t_k+1), i.e. the effort of step k + 1.
    compared = 0
    for raw in RECEIVED.get("/arm/segment_02/state", []):
        m = ts.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        b = in_bag((m.header.stamp.sec, m.header.stamp.nanosec))
        if b is not None:
            assert (m.position[0], m.velocity[0]) == (b.position[1], b.velocity[1])
            compared += 1
    for raw in RECEIVED.get("/arm/segment_04/command", []):
        m = ts.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        if not len(m.effort):
            continue    # the start handshake
        b = in_bag(divmod((m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec) + dt_ns, 1_000_000_000))
        if b is not None:
            assert m.effort[0] == b.effort[3]
            compared += 1
    assert compared >= 10, compared
    for topic in RECEIVED.get("layout_topics", []):
        if topic not in ("/arm/scene", "/arm/status"):
            assert topic in schemas, f"the layout's {topic} is not in the bag"
    ch_schema = {}
    from mcap.reader import make_reader
    with open(arm.out_dir / "bag" / "bag_0.mcap", "rb") as f:
        for sch, ch, _ in make_reader(f).iter_messages(topics=["/arm/joint_states"]):
            ch_schema = sch.data.decode()
            break
    from rosio.interfaces import complete_definition
    assert ch_schema == complete_definition("sensor_msgs/msg/JointState")


def test_bridge_refuses_bad_parameters_and_a_busy_port(domain_id):
    """Bad parameters or a port in use: one error line and exit status 2, nothing left running."""
    import socket
    env = node_env({"ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    r = subprocess.run([sys.executable, "-m", "soft_arm.foxglove_bridge", "--ros-args", "-p", "port:=70000"],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "/arm/foxglove_bridge: port=70000" in r.stderr
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "soft_arm.foxglove_bridge", "--ros-args", "-p", f"port:={port}"],
                           env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "cannot listen" in r.stderr
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "spawn.py"), "--n", "4", "--foxglove", "host:notaport"],
                       env=node_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--foxglove" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_killed_segment_is_marked_dead_in_the_scene_and_the_status():
    """SIGKILL one segment of a running arm: the scene greys it with a mark, the status lists it."""
    with spawned_arm(n=N, mode="realtime", duration=0,
                     extra_args=("--foxglove", "127.0.0.1:0", "--no-plot")) as arm:
        t0 = time.monotonic()
        while not (arm.out_dir / "foxglove.json").exists():
            assert time.monotonic() - t0 < 30, "the bridge never wrote its port file"
            time.sleep(0.1)
        url = json.loads((arm.out_dir / "foxglove.json").read_text())["url"]

        async def go():
            c = await Client.connect(url)
            await c.subscribe(["/arm/scene", "/arm/status"])
            await c.pump(until=lambda: c.data.get(0) and c.data.get(1), timeout=20)
            alive = json.loads(c.data[0][-1][1])["entities"][0]
            os.kill(arm.spawn_state()["pids"]["segment_03"], signal.SIGKILL)

            def marked():
                if not (c.data.get(0) and c.data.get(1)):
                    return False
                ent = json.loads(c.data[0][-1][1])["entities"][0]
                return bool(ent["cubes"]) and json.loads(c.data[1][-1][1])["dead_segments"] == [3]
            ok = await c.pump(until=marked, timeout=30)
            await c.close()
            return alive, ok, c
        alive, ok, c = run(go())
    assert alive["cubes"] == [] and all(ln["color"]["a"] == 1.0 for ln in alive["lines"])
    last = json.loads(c.data[1][-1][1])
    assert ok, (json.loads(c.data[0][-1][1])["entities"][0]["texts"], last["dead_segments"], last["fallback_modes"])
    ent = json.loads(c.data[0][-1][1])["entities"][0]
    assert [t["text"] for t in ent["texts"]] == ["segment 3 dead"]
    assert ent["lines"][2]["color"] == {"r": 0.25, "g": 0.25, "b": 0.25, "a": 1.0}
