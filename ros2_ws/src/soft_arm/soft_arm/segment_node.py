"""Segment node: senses itself, listens to its two neighbours, applies its row of K.

One executable, started once per segment with its own name and gain file::

    segment_node --ros-args -r __node:=segment_07 -r __ns:=/arm \\
        --params-file gains/segment_07.yaml -p u_max:=50.0

or hosting several segments in one process (``--segments 1-40``, one params file per segment).

Topics (relative to /arm): subscribes ``segment_NN/sensor`` (own) and the neighbours'
``segment_MM/state``; publishes ``segment_NN/state`` and ``segment_NN/command``, all
sensor_msgs/JointState stamped with the sim time t_k of their step (``arm.messages``). The gains
are read-only parameters validated by ``synthesis.gains.segment_from_params``; a bad set is
refused with one error line and exit status 2. Imports neither scipy nor cvxpy.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import rclpy
from arm.names import parse_segment_list
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.utilities import remove_ros_args
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from arm.control_law import SegmentLaw
from arm.degraded import MODE_FRAMES
from arm.node_params import SEGMENT_PARAMS
from arm.messages import dt_ns_of_rate, parse_run_state, ready_frame, stamp_of_step
from arm.segment import SegmentCore, Throttle
from arm.wire import decode_joint_state, encode_joint_state
from arm.names import (DIAGNOSTICS_TOPIC, NAMESPACE, ROSTER_TOPIC, RUN_STATE_TOPIC, command_topic, segment_label,
                       segment_node_fqn, sensor_topic, state_topic)
from arm.rogue import POLL_S
from common.atomic import write_json_atomic
from common.errors import GainFileError
from synthesis.gains import PARAM_DESCRIPTIONS, segment_from_params

from soft_arm.qos import DIAGNOSTICS_QOS, ROSTER_QOS, RUN_STATE_QOS, step_qos
from soft_arm.rogue_graph import GraphLook, own_gid
from soft_arm.runtime import declare_from_schema, drain, run_node, shutdown_watchdog, spin_once, stamp_ns

__all__ = ["SegmentNode", "main"]

#: Wall time the final /diagnostics status may take to be acknowledged, for all nodes of a process, s.
FINAL_ACK_S = 2.0
#: Before the handshake, how often a segment whose endpoints are not all matched says which are not, s.
WAIT_LOG_S = 10.0


class SegmentNode(Node):
    """One segment of the arm.

    Parameters
    ----------
    name : str or None
        Node name; None keeps the executable's (``-r __node:=segment_NN`` remaps it).
    context : rclpy.Context, optional
    """

    _final_ack_until = None      # monotonic deadline of the final statuses' acknowledgement (write_stats)

    def __init__(self, name: str | None = None, *, context=None):
        super().__init__(name or "segment", namespace=NAMESPACE, context=context)
        self.gains = self._read_gains()
        p = declare_from_schema(self, SEGMENT_PARAMS)
        g = self.gains
        self.index, self.n = g.segment_index, g.n_segments
        self.label = segment_label(self.index, self.n)
        self.dt_ns = dt_ns_of_rate(g.control_rate_hz)
        self.law = SegmentLaw(g.k_w, g.k_v, self.index, self.n, float(p["u_max"]))
        self.nb_timeout = float(p["neighbour_timeout_s"])
        self.stats_file = str(p["stats_file"])
        self.ready_resend = float(p["ready_resend_s"])
        self.realtime = p["mode"] == "realtime"
        self.core = SegmentCore(self.law, self.dt_ns, bands=g.bands(), reconfigure=bool(p["reconfigure"]),
                                recover_steps=int(p["recover_steps"]), on_rogue=str(p["on_rogue"]),
                                realtime=self.realtime,
                                neighbour_deadline_periods=float(p["neighbour_deadline_periods"]))
        self._gone_at = -1.0         # last look at the neighbours' writers (real time: lease expired?)
        self._gone = ()
        self.callbacks = 0           # callbacks run (drain stops at the first spin that ran none)
        self.cpu_at_start = None     # process CPU time at the first sensor, s
        if not self.core.has_fallback:
            self.get_logger().info("no fallback rows (gain format 1): a lost neighbour's terms are dropped")
        self.throttle = Throttle(float(p["log_throttle_s"]))
        self.diag_period = float(p["diagnostics_period_s"])
        self._diag_sent_at = None
        self._diag_mode = None
        self._final_sent = False
        self._ready_sent_at = None
        self.gain_digest = str(p["gain_digest"])
        self.expect_recorder = bool(p["expect_recorder"])
        self.host_lost_timeout = float(p["host_lost_timeout_s"])
        self.run_start_timeout = float(p["run_start_timeout_s"])
        self._t_created = time.monotonic()
        self._wait_logged_at = self._t_created
        self._alive_at = None        # last sensor or run state (the simulator host's signs of life)
        self.run_phase = None
        self.run_end = None          # (exit status, line) once the run has ended for this node
        self._create_endpoints(p)

    def _read_gains(self):
        """The gain row from the read-only parameters, checked to be this node's (``synthesis.gains``)."""
        fqn = self.get_fully_qualified_name()
        ro = {k: ParameterDescriptor(description=d, read_only=True, dynamic_typing=True)
              for k, d in PARAM_DESCRIPTIONS.items()}
        values = {}
        for k in PARAM_DESCRIPTIONS:
            v = self.declare_parameter(k, None, ro[k]).value
            if v is not None:
                values[k] = list(v) if not isinstance(v, (str, int, float, bool)) else v
        gains = segment_from_params(values, fqn)
        want = segment_node_fqn(gains.segment_index, gains.n_segments)
        if fqn != want:
            raise GainFileError(fqn, "segment_index",
                                f"{gains.segment_index} belongs to node {want!r}, not {fqn!r}")
        return gains

    def _create_endpoints(self, p):
        """Step topics, diagnostics, run state and roster, each neighbour's state."""
        STEP_QOS = step_qos(p["mode"])
        self.pub_state = self.create_publisher(JointState, state_topic(self.index, self.n), STEP_QOS)
        self.pub_cmd = self.create_publisher(JointState, command_topic(self.index, self.n), STEP_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        # The step topics are taken and published as CDR bytes (arm.wire): rclpy's conversion to
        # and from message objects cost more per step than the rest of the callback.
        self.sub_sensor = self.create_subscription(JointState, sensor_topic(self.index, self.n),
                                                   self._on_sensor, STEP_QOS, raw=True)
        self.sub_run_state = self.create_subscription(String, RUN_STATE_TOPIC, self._on_run_state, RUN_STATE_QOS)
        # Who may publish (docs/GRAPH.md): the own writers' GIDs go with the handshake, the
        # simulator's roster says whom to trust on the sensor and the neighbours' state topics.
        self.gids = {"state": own_gid(self, self.pub_state.topic_name),
                     "command": own_gid(self, self.pub_cmd.topic_name)}
        self.sub_roster = self.create_subscription(String, ROSTER_TOPIC, self._on_roster, ROSTER_QOS)
        self._graph_at = None
        self._look = GraphLook(self, per_look=1)     # three topics: counted each look, one listed in turn
        self.sub_nb = {}
        for j in self.law.neighbours():
            self.sub_nb[j] = self.create_subscription(
                JointState, state_topic(j, self.n), lambda m, j=j: self._on_neighbour(j, m), STEP_QOS, raw=True)
        self._names = (self.label,)
        self._where = {j: f"segment {j} state" for j in self.sub_nb}

    # -- handshake ------------------------------------------------------------------------
    def _matches(self):
        """(what, matched count, count needed) of each endpoint the handshake waits for, lazily."""
        rec = 1 if self.expect_recorder else 0     # the recorder reads state and command too
        yield "sensor writers", self.sub_sensor.get_publisher_count(), 1
        for j, s in self.sub_nb.items():
            yield f"segment {j} state writers", s.get_publisher_count(), 1
        yield "state readers", self.pub_state.get_subscription_count(), len(self.sub_nb) + rec
        yield "command readers", self.pub_cmd.get_subscription_count(), 1 + rec

    def matched(self) -> bool:
        """Own subscriptions see their publishers and own publishers see their readers."""
        return all(have >= need for _, have, need in self._matches())

    def unmatched(self) -> str:
        """What :meth:`matched` still waits for, one line ("" once matched): for a start that hangs."""
        return ", ".join(f"{what} {have} of {need}" for what, have, need in self._matches() if have < need)

    def timeout_due(self, now: float) -> bool:
        """A neighbour timeout (lockstep) or the neighbour deadline (real time) would fire now, before
        queued messages are looked at."""
        if self.realtime:
            d = self.core.deadline()
            return d is not None and now >= d
        return self.core.timeout_due(now, self.nb_timeout)

    def deadline(self):
        """Real time: wall time of the current step's neighbour deadline, or None."""
        return self.core.deadline()

    def on_deadline(self, now: float) -> None:
        """Real time: the neighbour deadline has passed: the command goes out with what is in."""
        out, notes = self.core.at_deadline(now)
        self._publish_command(out)
        if notes:
            self._report(notes)

    def _gone_neighbours(self, now: float) -> tuple:
        # A neighbour whose state writer is no longer matched: it left, or its participant's lease
        # expired. Looked at every 50 ms (two rcl calls), not every step.
        if now - self._gone_at >= 0.05:
            self._gone_at = now
            self._gone = tuple(j for j, s in self.sub_nb.items() if s.get_publisher_count() == 0)
        return self._gone

    def poll(self, now: float) -> None:
        """Handshake until the first sensor; neighbour timeouts afterwards. Called from the spin loop."""
        # The roster exists once the run has started: a node that sees it (or a sensor) before it
        # sent its handshake was started mid-run (respawned).
        running = self.core.steps.current is not None or self.core.rogue_watch.known()
        if not running:
            if (self._ready_sent_at is None or now - self._ready_sent_at >= self.ready_resend) and self.matched():
                self._send_ready(now)
                if self._ready_sent_at is None:
                    self.get_logger().info("ready: subscriptions and publications matched")
                self._ready_sent_at = now
            elif self._ready_sent_at is None and now - self._wait_logged_at >= WAIT_LOG_S:
                self._wait_logged_at = now
                self.get_logger().info(f"waiting for matches: {self.unmatched() or 'none missing now'}")
            return
        if self._ready_sent_at is None and self.pub_cmd.get_subscription_count() >= 1:
            # Not needed to rejoin (the simulator waits for a segment again once it has caught
            # up), but it announces this process's new writers as soon as the simulator can hear
            # it, so that the old ones are retired rather than the new ones taken for strangers.
            self._send_ready(now)
            self._ready_sent_at = now
            self.get_logger().info("joined a running arm: new publishers announced")
        if self.core.steps.current is None:
            return
        if self.realtime:
            out, notes = self.core.check_silence(now, self.nb_timeout, self._gone_neighbours(now))
        else:
            out, notes = self.core.expire(now, self.nb_timeout)
        if notes:
            self._report(notes)
        self._publish_command(out)
        if self.core.rogue_watch.known() and (self._graph_at is None or now - self._graph_at >= POLL_S):
            self._graph_at = now
            self._report(self.core.on_graph(self._look(self.core.watched_topics()), now))
            self._try_command()      # a neighbour lost to a rogue may complete the step
        if (self._diag_sent_at is None or now - self._diag_sent_at >= self.diag_period
                or self.core.mode != self._diag_mode):
            self.publish_diagnostic(now)

    def _send_ready(self, now: float) -> None:
        """The handshake: the gain digest and this node's publisher GIDs (``arm.messages.ready_frame``)."""
        for kind, pub in (("state", self.pub_state), ("command", self.pub_cmd)):
            if not self.gids[kind]:
                self.gids[kind] = own_gid(self, pub.topic_name)
        m = JointState()
        m.header.frame_id = ready_frame(self.gain_digest, self.gids)
        m.name = [self.label]
        self.pub_cmd.publish(m)

    def publish_diagnostic(self, now: float, final: bool = False) -> None:
        """The segment's status on /diagnostics (mode, switches, counters); ``final``: its last one."""
        level, message, values = self.core.diagnostic()
        if final:
            values = [*values, ("final", "true")]
        st = DiagnosticStatus(level=bytes([level]), name=f"{NAMESPACE.strip('/')}/{self.label}",
                              message=message, hardware_id=self.label,
                              values=[KeyValue(key=k, value=v) for k, v in values])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)
        self._diag_sent_at = now
        self._diag_mode = self.core.mode

    # -- callbacks: message in, core, message out -------------------------------------------
    def _report(self, notes) -> None:
        for note in notes:
            if note.kind == "rogue":        # once per rogue found or gone: never throttled
                self.get_logger().warning(note.text)
            elif self.throttle.allow(note.kind, time.monotonic()):
                if note.kind == "mode":     # rclpy: one severity per call site
                    self.get_logger().info(note.text)
                else:
                    self.get_logger().warning(note.text)

    def _on_run_state(self, msg: String) -> None:
        self._alive_at = time.monotonic()
        phase, detail = parse_run_state(msg.data)
        if phase is None:
            if self.throttle.allow("run_state", self._alive_at):
                self.get_logger().warning(f"malformed run state {detail!r}: ignored")
            return
        self.run_phase = phase
        if self.run_end is None and phase == "finished":
            self.run_end = (0, f"run finished at step {detail}")
        elif self.run_end is None and phase == "aborted":
            self.run_end = (4, f"run aborted: {detail}")

    def _on_roster(self, msg: String) -> None:
        self._report(self.core.on_roster(msg.data))

    def check_host(self, now: float):
        """The run's end for this node, or None: finished (0), aborted (4), simulator host lost (5)."""
        if self.run_end is None:
            if self._alive_at is None:
                if self.run_start_timeout > 0 and now - self._t_created > self.run_start_timeout:
                    self.run_end = (5, f"simulator host lost: no run state within {self.run_start_timeout:g} s")
            elif now - self._alive_at > self.host_lost_timeout:
                self.run_end = (5, f"simulator host lost: no sensor and no run state for "
                                   f"{self.host_lost_timeout:g} s")
        return self.run_end

    def _fields(self, data: bytes, where: str):
        """(name, position, velocity, effort, stamp ns) of a step topic's sample, or None (reported)."""
        f = decode_joint_state(data)
        if f is not None:
            return f[3], f[4], f[5], f[6], f.stamp_ns
        try:        # a payload arm.wire does not read exactly: rclpy's reading, as before
            m = deserialize_message(data, JointState)
        except Exception as e:  # noqa: BLE001  (a payload that does not decode must not stop the segment)
            if self.context.ok():
                self._report((self.core.undecodable(where, e),))
            return None
        return m.name, m.position, m.velocity, m.effort, stamp_ns(m.header.stamp)

    def _on_sensor(self, data: bytes) -> None:
        self.callbacks += 1
        self._alive_at = now = time.monotonic()
        if self.cpu_at_start is None:
            self.cpu_at_start = time.process_time()
        f = self._fields(data, "sensor")
        if f is None:
            return
        out, notes = self.core.on_sensor(*f, now)
        if notes:
            self._report(notes)
        if out is None:
            return
        sec, nsec = stamp_of_step(out.step, self.dt_ns)
        self.pub_state.publish(encode_joint_state(sec, nsec, "", self._names, (out.w,), (out.v,), ()))
        self._try_command()

    def _on_neighbour(self, j: int, data: bytes) -> None:
        self.callbacks += 1
        f = self._fields(data, self._where[j])
        if f is None:
            return
        notes = self.core.on_neighbour(j, *f, time.monotonic())
        if notes:
            self._report(notes)
        self._try_command()

    def _try_command(self) -> None:
        out, notes = self.core.try_command()
        self._publish_command(out)
        if notes:
            self._report(notes)

    def _publish_command(self, out) -> None:
        if out is None:
            return
        sec, nsec = stamp_of_step(out.step, self.dt_ns)
        # frame_id: the row it was computed with
        self.pub_cmd.publish(encode_joint_state(sec, nsec, MODE_FRAMES[out.mode], self._names, (), (), (out.u,)))

    # -- results ----------------------------------------------------------------------------
    def stats(self) -> dict:
        end = {"run_end": self.run_end[1], "run_end_status": self.run_end[0]} if self.run_end else {}
        # CPU of the whole process (its DDS threads too) from the first sensor on, from its own clock.
        cpu = None if self.cpu_at_start is None else time.process_time() - self.cpu_at_start
        return {**self.core.stats(), "pid": os.getpid(), "cpu_s": cpu, **end}

    def write_stats(self) -> None:
        """The stats file, then the same counters as the final ``/diagnostics`` status.

        Called once the node has stopped spinning, so the two agree; the simulator host collects the
        final status of segments whose stats file is on another host. Not sent once the context is
        gone (a stop signal); not waited for when the simulator host is lost (nobody would answer).
        """
        if self.stats_file:
            write_json_atomic(self.stats_file, self.stats())
        if self._final_sent or not self.context.ok():
            return
        self._final_sent = True
        try:
            self.publish_diagnostic(time.monotonic(), final=True)
            if self.run_end is None or self.run_end[0] != 5:
                # One bound for all nodes of the process: a reader that went away without saying so
                # (a process ended by os._exit) stays matched, and would cost each node the whole wait.
                cls = type(self)
                if cls._final_ack_until is None:
                    cls._final_ack_until = time.monotonic() + FINAL_ACK_S
                left = cls._final_ack_until - time.monotonic()
                if left > 0:
                    self.pub_diag.wait_for_all_acked(Duration(seconds=left))
        except (Exception, KeyboardInterrupt):  # noqa: BLE001  (a stop under way: the stats file counts)
            pass


def parse_segments(text: str) -> list:
    """The ``--segments`` grammar (``arm.names.parse_segment_list``) for argparse.

    Raises ``argparse.ArgumentTypeError`` (argparse prints it as one line, exit 2).
    """
    try:
        return parse_segment_list(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _write_stats(nodes):
    for node in nodes:
        try:
            node.write_stats()
        except OSError as e:
            print(f"error: cannot write stats: {e}", file=sys.stderr)


def _spin(run) -> int:
    """The segments' loop: timeouts, polls, and the end of the run (``/arm/run_state``, host lost)."""
    nodes, ex = run.nodes, run.ex
    shutdown_watchdog(rclpy.ok, lambda: _write_stats(nodes), lambda: run.rc)
    last_poll = 0.0
    log = nodes[0].get_logger()
    realtime = any(node.realtime for node in nodes)

    def count():
        return sum(node.callbacks for node in nodes)
    while True:
        wait = 0.02
        if realtime:
            # Wake at the nearest neighbour deadline (real time), not at the next poll.
            ds = [d for d in (node.deadline() for node in nodes) if d is not None]
            if ds:
                wait = min(wait, max(0.0, min(ds) - time.monotonic()))
        if not spin_once(ex, wait, rclpy.ok, lambda e: log.error(f"executor: {e}", throttle_duration_sec=5.0)):
            break
        now = time.monotonic()
        if realtime:
            due = [node for node in nodes if node.timeout_due(now)]
            if due:
                drain(ex, 4 * len(nodes) + 8, rclpy.ok, count)   # what is queued first
                now = time.monotonic()
                for node in due:
                    node.on_deadline(now)
        if now - last_poll >= 0.01:
            last_poll = now
            if not realtime and any(node.timeout_due(now) for node in nodes):
                drain(ex, 4 * len(nodes) + 8, rclpy.ok, count)
                now = time.monotonic()
            for node in nodes:
                node.poll(now)
            ends = [e for e in (node.check_host(now) for node in nodes) if e is not None]
            if ends:
                # Publish nothing further; one line says why (the spawner reads it).
                run.rc, line = max(ends)
                (log.error if run.rc else log.info)(line)
                if run.rc != 5:
                    # The recorder must still get the last samples: a writer that exits
                    # before its readers acknowledged takes the unrepaired ones with it.
                    for node in nodes:
                        for pub in (node.pub_state, node.pub_cmd):
                            try:
                                pub.wait_for_all_acked(Duration(seconds=3.0))
                            except Exception:  # noqa: BLE001  (best effort at the end)
                                pass
                break
    return run.rc


def main(argv=None) -> int:
    """Entry point of ``segment_node``: 0 clean stop (SIGINT included) or run finished, 2 refused start,
    1 crash, 4 run aborted, 5 simulator host lost (``/arm/run_state``)."""
    argv = sys.argv if argv is None else argv
    ap = argparse.ArgumentParser(prog="segment_node", description=__doc__.splitlines()[0])
    ap.add_argument("--segments", default=None, type=parse_segments,
                    help="host these segments in one process: N, A-B or a comma list (e.g. 1,3,6-8); node "
                         "names segment_NN; --n is then required. Default: one node named by -r __node:=segment_NN")
    ap.add_argument("--n", type=int, default=None, help="number of segments N (with --segments)")
    ap.add_argument("--executor", default="events", choices=("events", "single"))
    args = ap.parse_args(remove_ros_args(argv)[1:])
    if args.segments and args.n is None:
        ap.error("--segments needs --n")
    if args.segments and args.segments[-1] > args.n:
        ap.error(f"--segments {args.segments[-1]} is beyond --n {args.n}")
    return run_node(lambda: (SegmentNode(None if i is None else segment_label(i, args.n))
                             for i in (args.segments or [None])),
                    _spin, args=argv, executor=args.executor, finish=lambda run: _write_stats(run.nodes))


if __name__ == "__main__":
    sys.exit(main())
