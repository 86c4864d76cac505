"""Foxglove bridge node: the running arm, live, in Foxglove (a WebSocket server on the graph).

    python -m soft_arm.foxglove_bridge --ros-args -p port:=8765 -p n_segments:=40

A foxglove-sdk WebSocket server (subprotocol ``foxglove.sdk.v1``) that advertises the arm's ROS
topics as ``cdr`` channels with ``ros2msg`` schemas (so Foxglove's own ROS panels decode them),
a 3D scene (``/arm/scene``, foxglove.SceneUpdate) and a status channel (``/arm/status``), and
offers the simulator's kick and reset as protocol services. ROS subscriptions exist only while
a client watches a channel that needs them. Names and schemas: docs/GRAPH.md, "Live view".

The SDK calls the listener and the service handlers on its own threads; they only queue work
for the main thread, which owns every rclpy object (rclpy is not thread-safe).
Exit status: 0 clean stop (SIGINT/SIGTERM included), 2 refused parameters or a port that cannot
be bound, 1 a crash (traceback in the log).
"""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import struct
import sys
import threading
import time

import foxglove
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from foxglove import Channel, MessageSchema, Schema, Service, ServiceSchema, StatusLevel
from foxglove.websocket import Capability, ServerListener
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from arm.live import (SCENE_SCHEMA, SCENE_SCHEMA_NAME, STATUS_SCHEMA, STATUS_SCHEMA_NAME,
                      StatusBoard, scene_update)
from arm.messages import dt_ns_of_rate
from arm.names import (APPLIED_TOPIC, BRIDGE_NODE, DIAGNOSTICS_TOPIC, JOINT_STATES_TOPIC, KICK_SERVICE, MARKER_TOPIC,
                       NAMESPACE, RESET_SERVICE, SCENE_TOPIC, STATUS_TOPIC, command_topic, sensor_topic, state_topic)
from arm.node_params import BRIDGE_PARAMS
from rosio import interfaces
from rosio.cdr import cdr_size
from common.atomic import write_json_atomic
from common.errors import ParameterError

from rosio.interfaces import message_fields
from soft_arm.runtime import declare_from_schema, run_node, spin_once

__all__ = ["FoxgloveBridge", "main"]

#: Readers of the bridge: best effort, so a slow viewer never makes a writer of the arm wait or resend.
VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
#: The marker: reliable transient-local, so a client gets the current shape at once (one message per
#: marker_every steps; the simulator's keep-last writer never waits for this reader).
MARKER_VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK_TOPIC = "/clock"
TICK_S = 0.01      # bookkeeping period: queued subscriptions and calls, graph poll, status
TRIGGER = "std_srvs/srv/Trigger"
_STAMP = {0: struct.Struct(">iI").unpack_from, 1: struct.Struct("<iI").unpack_from}


def _stamp_first(type_name: str) -> bool:
    """Whether the type's first field is a Header or a Time, so its CDR starts with the stamp."""
    try:
        fields = message_fields(type_name)
    except (LookupError, ValueError):
        return False
    return bool(fields) and fields[0].array is None and fields[0].base in (
        "std_msgs/msg/Header", "builtin_interfaces/msg/Time")


class _Listener(ServerListener):
    """foxglove ServerListener: subscriptions as they come and go, queued for the main thread."""

    def __init__(self, q):
        self.q = q

    def on_subscribe(self, client, channel):
        self.q.put(("sub", client.id, channel.id))

    def on_unsubscribe(self, client, channel):
        self.q.put(("unsub", client.id, channel.id))


def _fixed_topics(n):
    """``(topic, ros type)`` of the channels that exist from the start.

    The whole arm per step first (what the bag holds), then the per-segment topics.
    """
    fixed = [(f"{NAMESPACE}/{JOINT_STATES_TOPIC}", "sensor_msgs/msg/JointState"),
             (CLOCK_TOPIC, "rosgraph_msgs/msg/Clock"),
             (f"{NAMESPACE}/{MARKER_TOPIC}", "visualization_msgs/msg/Marker"),
             (f"{NAMESPACE}/{APPLIED_TOPIC}", "sensor_msgs/msg/JointState"),
             (DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray")]
    for i in range(1, n + 1):
        fixed += [(f"{NAMESPACE}/{t(i, n)}", "sensor_msgs/msg/JointState")
                  for t in (sensor_topic, state_topic, command_topic)]
    return fixed


class FoxgloveBridge(Node):
    """The bridge: a Foxglove WebSocket server whose channels are the arm's topics.

    Raises
    ------
    ParameterError
        When a parameter is out of range or the server cannot listen on host:port.
    """

    def __init__(self, *, context=None):
        super().__init__(BRIDGE_NODE, namespace=NAMESPACE, context=context)
        self._fx, self._interfaces = foxglove, interfaces
        self._Channel, self._Schema = Channel, Schema
        p = declare_from_schema(self, BRIDGE_PARAMS)
        self.p = p
        self.n = n = int(p["n_segments"])
        self.dt_ns = dt_ns_of_rate(float(p["control_rate_hz"]))
        self.board = StatusBoard(n, self.dt_ns, float(p["dead_after_s"]))
        self.q = queue.SimpleQueue()
        self.ctx = foxglove.Context()
        self.channels = {}            # channel id -> topic
        self.by_topic = {}            # topic -> (Channel, ros type, fixed, stamp first)
        self.watchers = {}            # channel id -> set of client ids
        self.subs = {}                # ros topic -> subscription
        self.warned = set()           # topics with a "no publisher" status out
        self.marker_topic = f"{NAMESPACE}/{MARKER_TOPIC}"
        self.applied_topic = f"{NAMESPACE}/{APPLIED_TOPIC}"
        self._open_channels(_fixed_topics(n))
        self._last_marker = None      # (points, thickness, t_ns)
        self._applied_ns = None       # sim time of the newest applied commands
        self._scene_ns = None         # sim time of the newest scene sent
        self._last_status = 0.0
        self._last_poll = 0.0
        self.svc_clients = {}         # service name -> rclpy client
        services = self._trigger_services()
        try:
            self.server = foxglove.start_server(
                name="softarm", host=p["host"], port=int(p["port"]), context=self.ctx,
                capabilities=[Capability.Services, Capability.Time], supported_encodings=["cdr", "json"],
                services=services, server_listener=_Listener(self.q))
        except Exception as e:   # the SDK raises RuntimeError for an address in use or a bad host
            raise ParameterError("port", f"{p['host']}:{p['port']}", f"cannot listen there: {e}") from None
        self.port = self.server.port
        self.url = f"ws://{p['host']}:{self.port}"
        if p["port_file"]:
            write_json_atomic(p["port_file"], {"host": p["host"], "port": self.port, "url": self.url,
                                               "pid": os.getpid()})
        self.get_logger().info(f"listening on {self.url} (subprotocol foxglove.sdk.v1), "
                               f"{len(self.by_topic)} ROS channels")

    def _open_channels(self, fixed):
        """The scene and status channels, then one channel per ``(topic, ros type)`` of ``fixed``."""
        Channel, Schema = self._Channel, self._Schema
        self.scene = Channel(SCENE_TOPIC, message_encoding="json", context=self.ctx,
                             schema=Schema(name=SCENE_SCHEMA_NAME, encoding="jsonschema",
                                           data=json.dumps(SCENE_SCHEMA).encode()))
        self.status_ch = Channel(STATUS_TOPIC, message_encoding="json", context=self.ctx,
                                 schema=Schema(name=STATUS_SCHEMA_NAME, encoding="jsonschema",
                                               data=json.dumps(STATUS_SCHEMA).encode()))
        self.scene_id, self.status_id = self.scene.id(), self.status_ch.id()
        self.channels[self.scene_id] = SCENE_TOPIC
        self.channels[self.status_id] = STATUS_TOPIC
        for topic, type_name in fixed:
            self._advertise(topic, type_name, fixed=True)

    def _trigger_services(self):
        """The kick and reset services, each a ``std_srvs/srv/Trigger`` called over the WebSocket."""
        Schema = self._Schema
        req_def, resp_def = interfaces.service_definitions(TRIGGER)
        services = []
        for rel in (KICK_SERVICE, RESET_SERVICE):
            services.append(Service(f"{NAMESPACE}/{rel}", handler=self._on_service_call, schema=ServiceSchema(
                TRIGGER,
                request=MessageSchema(encoding="cdr", schema=Schema(name=f"{TRIGGER}_Request", encoding="ros2msg",
                                                                    data=req_def.encode())),
                response=MessageSchema(encoding="cdr", schema=Schema(name=f"{TRIGGER}_Response", encoding="ros2msg",
                                                                     data=resp_def.encode())))))
        return services

    # -- channels ---------------------------------------------------------------------------
    def _advertise(self, topic, type_name, fixed):
        schema = self._Schema(name=type_name, encoding="ros2msg",
                              data=self._interfaces.complete_definition(type_name).encode())
        ch = self._Channel(topic, message_encoding="cdr", schema=schema, context=self.ctx)
        cid = ch.id()
        self.channels[cid] = topic
        self.by_topic[topic] = (ch, type_name, fixed, _stamp_first(type_name), cid)

    def _unadvertise(self, topic):
        ch, _, _, _, cid = self.by_topic.pop(topic)
        self.channels.pop(cid, None)
        self.watchers.pop(cid, None)
        ch.close()   # the SDK unadvertises it and ends its subscriptions

    def watched(self, topic) -> bool:
        ent = self.by_topic.get(topic)
        return ent is not None and bool(self.watchers.get(ent[4]))

    def _needed(self) -> set:
        """The ROS topics the watched channels need (empty while nobody watches anything)."""
        need = set()
        scene = bool(self.watchers.get(self.scene_id))
        status = bool(self.watchers.get(self.status_id))
        for cid, who in self.watchers.items():
            if who and cid in self.channels and self.channels[cid] in self.by_topic:
                need.add(self.channels[cid])
        if scene:
            # The marker and the commands applied with it: two messages every marker_every
            # steps, where the N command topics would be N per step.
            need.update((self.marker_topic, self.applied_topic))
        if status:
            need.add(DIAGNOSTICS_TOPIC)
        if need or scene or status:
            need.add(CLOCK_TOPIC)   # server time and the status' step
        return need

    def reconcile(self) -> None:
        """Create and drop ROS subscriptions so that exactly the needed ones exist."""
        need = self._needed()
        for topic in list(self.subs):
            if topic not in need:
                self.destroy_subscription(self.subs.pop(topic))
                if topic == self.applied_topic:
                    self.board.watch_commands(None)
        for topic in sorted(need - set(self.subs)):
            type_name = self.by_topic[topic][1]
            cls = self._interfaces.get_interface(type_name)
            qos = MARKER_VIEW_QOS if topic in (self.marker_topic, self.applied_topic) else VIEW_QOS
            self.subs[topic] = self.create_subscription(cls, topic, lambda b, t=topic: self._on_raw(t, b), qos,
                                                        raw=True)
            if topic == self.applied_topic and self.board.watch_since is None:
                self.board.watch_commands(time.monotonic())
            if self.watched(topic) and self.count_publishers(topic) == 0:
                self._no_publisher(topic)

    def _no_publisher(self, topic):
        self.warned.add(topic)
        self.server.publish_status(f"{topic}: no publisher on the graph; subscribed, data will flow when one "
                                   "appears", StatusLevel.Warning, id=f"no-publisher:{topic}")

    def poll_graph(self) -> None:
        """Advertise topics that appeared on the graph, drop those that left it."""
        seen = {}
        for name, types in self.get_topic_names_and_types():
            if types and not any(part.startswith("_") for part in name.split("/")):
                seen[name] = types[0]
        for topic, type_name in seen.items():
            if topic not in self.by_topic and topic not in (SCENE_TOPIC, STATUS_TOPIC):
                try:
                    self._advertise(topic, type_name, fixed=False)
                except (LookupError, ValueError):
                    pass   # a type whose definition is not installed here cannot be shown
        for topic, (_, _, fixed, _, _) in list(self.by_topic.items()):
            if not fixed and topic not in seen:
                self._unadvertise(topic)
        for topic in list(self.warned):
            if topic not in self.by_topic or self.count_publishers(topic) > 0:
                self.warned.discard(topic)
                self.server.remove_status([f"no-publisher:{topic}"])

    # -- messages ---------------------------------------------------------------------------
    def _on_raw(self, topic, data) -> None:
        ent = self.by_topic.get(topic)
        if ent is None:
            return
        ch, type_name, _, stamp_first, cid = ent
        watched = bool(self.watchers.get(cid))
        try:
            data = bytes(data[:cdr_size(type_name, data)])
        except ValueError:
            return   # not a whole message of its type: nothing to show
        t_ns = None
        if stamp_first and len(data) >= 12 and data[1] in _STAMP:
            sec, nsec = _STAMP[data[1]](data, 4)
            t_ns = sec * 1_000_000_000 + nsec
        if topic == CLOCK_TOPIC and t_ns is not None:
            self.board.on_clock(t_ns)
            self.server.broadcast_time(t_ns)
        elif topic == self.marker_topic:
            mk = deserialize_message(data, Marker)
            self._last_marker = ([(p.x, p.y, p.z) for p in mk.points], float(mk.scale.x) or 0.01, t_ns or 0)
            self.publish_scene()
        elif topic == self.applied_topic:
            now = time.monotonic()
            for i, u in enumerate(deserialize_message(data, JointState).effort[:self.n], start=1):
                if math.isfinite(u):    # nan: no command came in for that step (zero applied)
                    self.board.on_command(i, u, now)
            self._applied_ns = t_ns
            self.publish_scene()
        elif topic == DIAGNOSTICS_TOPIC:
            arr = deserialize_message(data, DiagnosticArray)
            self.board.on_diagnostics([(s.name, s.level, s.message, s.hardware_id,
                                        {kv.key: kv.value for kv in s.values})
                                       for s in arr.status])
        if watched:
            ch.log(data, log_time=t_ns if t_ns is not None else self._now_ns())

    def _now_ns(self) -> int:
        # messages without a stamp go out at the arm's time, so that they line up with the rest
        return self.board.clock_ns if self.board.clock_ns is not None else time.time_ns()

    def publish_scene(self) -> None:
        if self._last_marker is None or not self.watchers.get(self.scene_id):
            return
        points, thickness, t_ns = self._last_marker
        # once per marker, when the commands applied with it are in too (they follow it)
        if len(points) != self.n + 1 or t_ns != self._applied_ns or t_ns == self._scene_ns:
            return
        self._scene_ns = t_ns
        up = scene_update(points, self.board.commands, self.board.dead(time.monotonic()), thickness=thickness,
                          u_scale=float(self.p["u_scale"]), t_ns=t_ns)
        self.scene.log(json.dumps(up).encode(), log_time=t_ns)

    def publish_status(self, now) -> None:
        if self.watchers.get(self.status_id) and now - self._last_status >= float(self.p["status_period_s"]):
            self._last_status = now
            st = self.board.status(now)
            self.status_ch.log(json.dumps(st).encode(), log_time=self._now_ns())

    # -- services ---------------------------------------------------------------------------
    def _on_service_call(self, request):
        """SDK thread: check the payload, hand the call to the main thread, wait for the answer.

        An exception here becomes the protocol's ``serviceCallFailure`` with its text. (The SDK
        itself refuses a call whose encoding is not the request schema's, ``cdr``.)
        """
        enc, payload = request.encoding, bytes(request.payload)
        if enc == "cdr":
            if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
                raise ValueError(f"not a CDR {TRIGGER}_Request ({len(payload)} bytes)")
            try:
                deserialize_message(payload, Trigger.Request)
            except Exception as e:  # noqa: BLE001  (rclpy raises several types for bad bytes)
                raise ValueError(f"not a CDR {TRIGGER}_Request: {e}") from None
        else:
            raise ValueError(f"encoding {enc!r} is not supported (cdr)")
        done = threading.Event()
        box = {}
        self.q.put(("call", request.service_name, done, box))
        if not done.wait(float(self.p["service_timeout_s"])):
            box["late"] = True
            raise TimeoutError(f"{request.service_name}: no answer within {self.p['service_timeout_s']} s")
        if "error" in box:
            raise RuntimeError(box["error"])
        return bytes(serialize_message(box["response"]))

    def _call(self, name, done, box) -> None:
        """Main thread: forward one queued call to the simulator's ROS service."""
        cl = self.svc_clients.get(name)
        if cl is None:
            cl = self.svc_clients[name] = self.create_client(Trigger, name)
        if not cl.service_is_ready():
            box["error"] = f"{name}: the service is not on the graph"
            done.set()
            return
        fut = cl.call_async(Trigger.Request())

        def finished(f):
            if f.exception() is not None:
                box["error"] = f"{name}: {f.exception()}"
            else:
                box["response"] = f.result()
            done.set()
        fut.add_done_callback(finished)

    # -- loop -------------------------------------------------------------------------------
    def handle_queue(self) -> None:
        changed = False
        while True:
            try:
                item = self.q.get_nowait()
            except queue.Empty:
                break
            if item[0] == "sub":
                _, client, cid = item
                self.watchers.setdefault(cid, set()).add(client)
                changed = True
            elif item[0] == "unsub":
                _, client, cid = item
                self.watchers.get(cid, set()).discard(client)
                changed = True
            elif item[0] == "call":
                self._call(*item[1:])
        if changed:
            self.reconcile()
            if self.watchers.get(self.scene_id):
                self.publish_scene()

    def tick(self, now) -> None:
        self.handle_queue()
        if now - self._last_poll >= float(self.p["graph_poll_s"]):
            self._last_poll = now
            self.poll_graph()
        self.publish_status(now)

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception:  # noqa: BLE001  (stopping twice, or the runtime already gone)
            pass


def _spin(run) -> None:
    node = run.node
    log = node.get_logger()
    last_tick = 0.0
    while spin_once(run.ex, 0.02, rclpy.ok, lambda e: log.error(f"executor: {e}", throttle_duration_sec=5.0)):
        now = time.monotonic()
        if now - last_tick >= TICK_S:   # not after every message: up to 40 per step arrive
            last_tick = now
            node.tick(now)


def main(argv=None) -> int:
    """Entry point of ``foxglove_bridge``: 0 stopped, 2 refused parameters or port, 1 crashed."""
    return run_node(FoxgloveBridge, _spin, args=sys.argv if argv is None else argv,
                    executor=lambda node: node.p["executor"], finish=lambda run: run.node.close(),
                    stop_signals=(signal.SIGTERM,), name=f"/{NAMESPACE.strip('/')}/{BRIDGE_NODE}")


if __name__ == "__main__":
    sys.exit(main())
