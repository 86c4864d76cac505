"""The CLI's own node on the graph, and graph queries that wait for discovery.

DDS discovery is asynchronous: a fresh participant sees the other processes' nodes, topics
and services arrive over its first seconds, in bursts (see LIST_MIN_S). ros2cli's direct node
spins a fixed 0.5 s and can list a partial graph; here every graph query waits until the
snapshot (node names, topic names and types, service names and types) has stopped changing and
every endpoint belongs to a known node, or until the entity it looks for has appeared, within
a bounded time.
"""

from __future__ import annotations

import os
import time

import rclpy
import rclpy.executors
import rclpy.signals
from rclpy.qos import (QoSDurabilityPolicy, QoSHistoryPolicy, QoSPresetProfiles, QoSProfile,
                       QoSReliabilityPolicy)
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from ros2lite.cliargs import add_qos_arguments, add_strategy_arguments, discovery_timeout, nonnegative_int  # noqa: F401

__all__ = ["CliNode", "add_strategy_arguments", "add_qos_arguments", "qos_from_args",
           "absolute_name", "wait_for_graph", "node_names", "topic_names_and_types",
           "service_names_and_types", "is_hidden", "live_node_names"]

NODE_NAME_PREFIX = "_ros2cli"
# A fresh CLI process discovers a running graph in bursts, and a shorter minimum wait missed
# nodes under load (measured: docs/CLI.md, "Discovery"). Each participant re-announces
# itself every 3 s (Fast DDS's default announcement period), so after LIST_MIN_S every live
# participant has had one periodic announcement to reach us even if its first reply was lost.
# A listing is only trusted after LIST_MIN_S and a quiet graph for SETTLE_S.
LIST_MIN_S = 3.5
SETTLE_S = 1.0
EMPTY_WAIT_S = 3.0   # a graph with no other node is only believed after this long
# A name the user asked for is expected to exist: it is declared missing only after a longer
# wait (BENCHMARKS.md, "Measurements behind the code": EMPTY_WAIT_S was too short for it once).
TARGET_WAIT_S = 5.0
TARGET_SETTLE_S = 2.0
MAX_WAIT_S = discovery_timeout()
_POLL_S = 0.05


def is_hidden(name: str) -> bool:
    """A name whose last token (or any namespace token) starts with '_' (ros2cli's rule)."""
    return topic_or_service_is_hidden(name)


def absolute_name(name: str) -> str:
    """``foo`` -> ``/foo``; absolute names unchanged (ros2cli's get_absolute_node_name)."""
    if not name:
        return name
    return name if name.startswith("/") else "/" + name


_PROFILES = {"system_default": QoSPresetProfiles.SYSTEM_DEFAULT,
             "sensor_data": QoSPresetProfiles.SENSOR_DATA,
             "services_default": QoSPresetProfiles.SERVICES_DEFAULT,
             "parameters": QoSPresetProfiles.PARAMETERS,
             "parameter_events": QoSPresetProfiles.PARAMETER_EVENTS,
             "action_status_default": QoSPresetProfiles.ACTION_STATUS_DEFAULT,
             "best_available": QoSPresetProfiles.BEST_AVAILABLE,
             "unknown": QoSPresetProfiles.UNKNOWN}
_RELIABILITY = {"system_default": QoSReliabilityPolicy.SYSTEM_DEFAULT,
                "reliable": QoSReliabilityPolicy.RELIABLE,
                "best_effort": QoSReliabilityPolicy.BEST_EFFORT,
                "best_available": QoSReliabilityPolicy.BEST_AVAILABLE,
                "unknown": QoSReliabilityPolicy.UNKNOWN}
_DURABILITY = {"system_default": QoSDurabilityPolicy.SYSTEM_DEFAULT,
               "transient_local": QoSDurabilityPolicy.TRANSIENT_LOCAL,
               "volatile": QoSDurabilityPolicy.VOLATILE,
               "best_available": QoSDurabilityPolicy.BEST_AVAILABLE,
               "unknown": QoSDurabilityPolicy.UNKNOWN}
_HISTORY = {"system_default": QoSHistoryPolicy.SYSTEM_DEFAULT,
            "keep_last": QoSHistoryPolicy.KEEP_LAST,
            "keep_all": QoSHistoryPolicy.KEEP_ALL,
            "unknown": QoSHistoryPolicy.UNKNOWN}


def qos_overridden(args) -> bool:
    return any(getattr(args, k) is not None
               for k in ("qos_depth", "qos_history", "qos_reliability", "qos_durability"))


def qos_from_args(args) -> QoSProfile:
    """The preset named by ``--qos-profile`` with the explicit ``--qos-*`` overrides applied."""
    base = _PROFILES[args.qos_profile].value
    profile = QoSProfile(history=base.history, depth=base.depth, reliability=base.reliability,
                         durability=base.durability, lifespan=base.lifespan,
                         deadline=base.deadline, liveliness=base.liveliness,
                         liveliness_lease_duration=base.liveliness_lease_duration)
    if args.qos_history is not None:
        profile.history = _HISTORY[args.qos_history]
    if args.qos_depth is not None:
        profile.depth = args.qos_depth
    if args.qos_reliability is not None:
        profile.reliability = _RELIABILITY[args.qos_reliability]
    if args.qos_durability is not None:
        profile.durability = _DURABILITY[args.qos_durability]
    return profile


class CliNode:
    """A hidden node (``_ros2cli_<pid>``, no parameter services, no rosout) for one command.

    Use as a context manager; ``.node`` is the rclpy node.
    """

    def __init__(self, args=None, node_name: str | None = None):
        self._name = node_name or f"{NODE_NAME_PREFIX}_{os.getpid()}"
        self._sim_time = bool(getattr(args, "use_sim_time", False))
        self.spin_time = float(getattr(args, "spin_time", 0.5) or 0.0)
        self.node = None
        self.executor = None

    def __enter__(self):
        if not rclpy.ok():
            # No rclpy signal handler: Ctrl-C stays a plain KeyboardInterrupt in the main
            # thread (every wait here is short), instead of shutting the context down under
            # a running wait set, which surfaced as "context is not valid" errors.
            rclpy.init(args=[], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        params = None
        if self._sim_time:
            params = [rclpy.parameter.Parameter("use_sim_time", rclpy.Parameter.Type.BOOL, True)]
        self.node = rclpy.create_node(self._name, start_parameter_services=False,
                                      enable_rosout=False, parameter_overrides=params)
        # The command's own executor, made here: rclpy makes its global one at the first spin, and
        # a Ctrl-C inside that constructor left a half-built executor whose __del__ printed a
        # traceback (an endless ``topic pub`` spins first right after "beginning loop").
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        return self

    def __exit__(self, *exc):
        try:
            if self.executor is not None:
                self.executor.shutdown(timeout_sec=0.0)
            if self.node is not None:
                self.node.destroy_node()
        finally:
            if rclpy.ok():
                try:
                    rclpy.shutdown()
                except Exception:  # already shut down by the signal handler
                    pass
        return False

    def spin_once(self, timeout_sec: float = 0.1):
        self.executor.spin_once(timeout_sec=timeout_sec)


def node_names(node, include_hidden: bool = False) -> list[str]:
    """Fully qualified names of the nodes on the graph (sorted, duplicates kept)."""
    out = []
    for name, ns in node.get_node_names_and_namespaces():
        full = (ns.rstrip("/") + "/" + name) if ns != "/" else "/" + name
        if include_hidden or not name.startswith("_"):
            out.append(full)
    return sorted(out)


def _alive_locally(pid16: int) -> bool:
    """Whether a process whose pid has these low 16 bits runs here (Fast DDS keeps 16 bits)."""
    try:
        return any(int(p) & 0xFFFF == pid16 for p in os.listdir("/proc") if p.isdigit())
    except OSError:
        return True


def live_node_names(node, include_hidden: bool = False) -> list[str]:
    """:func:`node_names` without the ghosts of killed processes on this host.

    A process killed with SIGKILL never says goodbye: DDS keeps its participant, and its nodes,
    until the lease runs out (20 s by default), so a segment restarted within that time is
    listed twice. When a name appears more than once, the copies whose endpoints all belong to
    a participant of this host (same host bytes of the GUID prefix as this node's) whose process
    no longer exists (prefix bytes 4-5: the pid's low 16 bits) are left out. Unique names and
    other hosts' participants are never touched.
    """
    names = node_names(node, include_hidden)
    dup = {n for n in names if names.count(n) > 1}
    if not dup:
        return names
    own_host = _own_host_bytes(node)
    prefixes = {}
    for topic, _ in node.get_topic_names_and_types():
        for info in node.get_publishers_info_by_topic(topic) + node.get_subscriptions_info_by_topic(topic):
            ns = info.node_namespace
            full = (ns.rstrip("/") + "/" + info.node_name) if ns != "/" else "/" + info.node_name
            if full in dup:
                prefixes.setdefault(full, set()).add(bytes(info.endpoint_gid[:12]))
    out = list(names)
    for full in dup:
        dead = [p for p in prefixes.get(full, ()) if own_host is not None and p[2:4] == own_host
                and not _alive_locally(int.from_bytes(p[4:6], "little"))]
        for _ in range(min(len(dead), names.count(full) - 1)):
            out.remove(full)
    return out


_HOST = {}


def _own_host_bytes(node):
    """Host bytes of this process's GUID prefix (from a publisher it makes once, on a hidden topic)."""
    if "b" not in _HOST:
        try:
            from std_msgs.msg import Empty  # std_msgs: once per process, for the host probe
            pub = node.create_publisher(Empty, "/_ros2cli_host_probe", 1)
            for info in node.get_publishers_info_by_topic("/_ros2cli_host_probe"):
                if info.node_name == node.get_name():
                    _HOST["b"] = bytes(info.endpoint_gid[2:4])
                    break
            node.destroy_publisher(pub)
        except Exception:  # noqa: BLE001  (no way to tell: keep every copy)
            pass
        _HOST.setdefault("b", None)
    return _HOST["b"]


def topic_names_and_types(node, include_hidden: bool = False) -> list[tuple[str, list[str]]]:
    return sorted((n, list(t)) for n, t in node.get_topic_names_and_types()
                  if include_hidden or not is_hidden(n))


def service_names_and_types(node, include_hidden: bool = False) -> list[tuple[str, list[str]]]:
    return sorted((n, list(t)) for n, t in node.get_service_names_and_types()
                  if include_hidden or not is_hidden(n))


def _snapshot(node):
    return (tuple(node_names(node, True)),
            tuple((n, tuple(t)) for n, t in topic_names_and_types(node, True)),
            tuple((n, tuple(t)) for n, t in service_names_and_types(node, True)))


_UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw_dds_common's name for an endpoint whose node is unknown


def endpoints_resolved(node) -> bool:
    """True when the graph looks consistent: endpoints and nodes know each other.

    Node names travel on their own discovery topic (``ros_discovery_info``) and may arrive
    before or after the DDS endpoints of the same process: an endpoint whose node is not known
    yet, or a (non-hidden) node with no endpoint at all, means discovery is still under way.
    """
    for name, _ in node.get_topic_names_and_types():
        for info in (node.get_publishers_info_by_topic(name)
                     + node.get_subscriptions_info_by_topic(name)):
            if info.node_name.startswith(_UNKNOWN_NODE):
                return False
    for name, ns in node.get_node_names_and_namespaces():
        if name.startswith("_"):
            continue
        try:
            if not (node.get_publisher_names_and_types_by_node(name, ns)
                    or node.get_subscriber_names_and_types_by_node(name, ns)):
                return False
        except Exception:  # the node left between the two calls
            return False
    return True


def wait_for_graph(cli: CliNode, *, until=None, max_wait: float | None = None) -> bool:
    """Wait until discovery has settled (or ``until()`` is true); True if ``until`` was met.

    The graph is trusted once at least ``max(spin_time, LIST_MIN_S)`` has passed, the snapshot
    has been unchanged for ``SETTLE_S`` and every topic endpoint is attributed to a known node;
    a graph with no other node only after ``EMPTY_WAIT_S``. With ``until``, the wait ends as
    soon as it is true. ``max_wait`` (default ``ROS2LITE_DISCOVERY_TIMEOUT`` or 15 s) bounds it.
    """
    node = cli.node
    own = node.get_fully_qualified_name()
    limit = MAX_WAIT_S if max_wait is None else max_wait
    t0 = time.monotonic()
    last = None
    last_change = t0
    while True:
        if until is not None and until():
            return True
        snap = _snapshot(node)
        now = time.monotonic()
        if snap != last:
            last, last_change = snap, now
        own_only = all(n == own for n in snap[0])
        if until is None:
            settled = (now - t0 >= max(cli.spin_time, LIST_MIN_S)
                       and now - last_change >= SETTLE_S
                       and (not own_only or now - t0 >= EMPTY_WAIT_S))
        else:
            settled = (now - t0 >= max(cli.spin_time, TARGET_WAIT_S)
                       and now - last_change >= TARGET_SETTLE_S)
        if settled and until is None and not endpoints_resolved(node):
            settled = False
        if settled or now - t0 >= limit:
            return until is None and settled
        cli.spin_once(_POLL_S)
