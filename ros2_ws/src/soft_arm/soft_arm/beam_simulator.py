"""Beam simulator node: stands in for the physical arm.

Integrates the arm's plant (``plant``: the semi-discrete beam with the exact zero-order hold, or
the Cosserat rod of ``sim.rod``; ``sim.plant.make_plant``) at the control period of the gains,
publishes every segment's ``segment_NN/sensor`` and ``/clock``, and every step the whole arm on
``/arm/joint_states`` (the run's record: w, w_dot at t_k and the u applied over [t_k-1, t_k)),
collects the N ``segment_NN/command`` topics, and publishes the beam shape as a
visualization_msgs/Marker line strip. Refuses gains whose model hash differs from its own model.

Modes: ``lockstep`` (default) steps from t_k to t_k+1 only when all N commands stamped t_k are in
(so the distributed run is the offline discrete closed loop); ``realtime`` steps at wall-clock
rate and reuses a late command (or applies zero past the timeout); each command acts from its
arrival (the previous one held until the first actuator sample after it, ``actuator_period_s``).
Services (std_srvs/Trigger): ``beam_simulator/reset`` (back to the initial condition; sim time
keeps running) and ``beam_simulator/kick`` (adds ``kick_amplitude`` m/s to segment ``kick_segment``'s velocity).

At exit (end of ``duration``, SIGINT or SIGTERM) it writes ``run.npz`` and ``simulator.json`` to
``out_dir``, so an interrupted run still leaves complete files. The bag is the recorder's
(``soft_arm.recorder``, its own process).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker
from rclpy.duration import Duration

from arm.node_params import SIMULATOR_PARAMS
from arm.messages import dt_ns_of_rate, run_state_text, stamp_of_step
from arm.segment import Throttle
from arm.wire import decode_joint_state, encode_clock, encode_joint_state
from arm.simulator_core import SimulatorCore
from arm.names import (APPLIED_TOPIC, DIAGNOSTICS_TOPIC, JOINT_STATES_TOPIC, KICK_SERVICE, MARKER_TOPIC, NAMESPACE,
                       RESET_SERVICE, ROSTER_TOPIC, RUN_STATE_TOPIC, SIMULATOR_NODE, command_topic, parse_segment_label,
                       segment_label, sensor_topic)
from arm.rogue import POLL_S
from sim.beam import node_positions
from common.errors import ModelMismatchError, ParameterError
from common.atomic import atomic_file, write_json_atomic
from sim.params import BeamParams, ModelSpec
from sim.environment import Environment
from sim.plant import make_plant
from synthesis.gains import read_gain_dir

from soft_arm.qos import (CLOCK_QOS, JOINT_STATES_QOS, MARKER_QOS, ROSTER_QOS, RUN_STATE_QOS,
                          STATUS_READER_QOS, step_qos)
from soft_arm.rogue_graph import GraphLook, own_gid
from soft_arm.runtime import declare_from_schema, drain, run_node, spin_once, stamp_ns, stop_requested

__all__ = ["BeamSimulator", "main", "PARAMS"]

#: name -> (default, description), from the schema ``arm.node_params.SIMULATOR_PARAMS``.
PARAMS = {p.name: (p.default, p.description) for p in SIMULATOR_PARAMS}
#: After a stop signal, s: time for the final run state to be acknowledged (2 s at most) and the
#: segments' final statuses (``final_status_timeout_s``, 5 s) before the context goes down.
GRACE_S = 8.0
#: How often the run's progress file is rewritten, s (a display: docs/GRAPH.md "Progress on a terminal").
PROGRESS_PERIOD_S = 1.0


class _Stop(Exception):
    pass


class _Diverged(Exception):
    pass


class BeamSimulator(Node):
    """The simulated beam.

    Raises
    ------
    ModelMismatchError, GainFileError, ParameterError
        When the gains do not fit the model or a parameter is out of range.
    """

    def __init__(self, *, context=None):
        super().__init__(SIMULATOR_NODE, namespace=NAMESPACE, context=context)
        p = declare_from_schema(self, SIMULATOR_PARAMS)
        self.p = p
        self._configure(p)
        self._create_endpoints(p)
        self.rec_pub_wall = []       # wall time the sensors of each step went out (x, u: self.beam)
        self.t_ready_wall = None
        self.t_first_step_wall = None
        self.t_start_wall = time.time()
        self._label_tuples = [(label,) for label in self._labels]
        self._all_labels = tuple(self._labels)

        self.out = Path(p["out_dir"]) if p["out_dir"] else None
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)

    def _configure(self, p):
        """The model, the gains it must match, the rate and the simulator core, from the parameters ``p``."""
        beam = BeamParams(**{f.name: p[f.name] for f in dataclasses.fields(BeamParams)})
        self.spec = ModelSpec(params=beam, n=int(p["n_segments"]), bc=p["bc"], damping=float(p["damping"]),
                              damping_model=p["damping_model"])
        if not p["gains_dir"]:
            raise ParameterError("gains_dir", "", "the simulator needs the gain directory (model hash and rate)")
        gs = read_gain_dir(p["gains_dir"], n=self.spec.n)
        if gs.model_hash != self.spec.hash:
            raise ModelMismatchError(
                f"gains {p['gains_dir']} were made for model {gs.model_hash}, this simulator's model is "
                f"{self.spec.hash} (N={self.spec.n}, bc={self.spec.bc}, damping={self.spec.damping})")
        self.n = n = self.spec.n
        self.rate = gs.rate_hz
        self.dt = 1.0 / self.rate
        self.dt_ns = dt_ns_of_rate(self.rate)
        self.mode = p["mode"]
        dur = float(p["duration"])
        self.plant = self._make_plant(p)
        kick_segment = int(p["kick_segment"]) or n
        if not 1 <= kick_segment <= n:
            raise ParameterError("kick_segment", kick_segment, f"must be in [1, {n}] (0: the tip)")
        self.core = SimulatorCore(self.plant, dt_ns=self.dt_ns, mode=self.mode,
                                  timeout=float(p["command_timeout_s"]),
                                  total_steps=int(round(dur / self.dt)) if dur > 0 else None,
                                  kick_segment=kick_segment, kick_amplitude=float(p["kick_amplitude"]),
                                  w_max=float(p["w_max"]), gain_digest=str(p["gain_digest"]),
                                  on_rogue=str(p["on_rogue"]), actuator_period=float(p["actuator_period_s"]))
        self.beam = self.core.beam
        self.positions = node_positions(self.spec)
        self.marker_every = int(p["marker_every"])
        self._labels = [segment_label(i, n) for i in range(1, n + 1)]
        self.throttle = Throttle(5.0)

    def _create_endpoints(self, p):
        """Publishers, subscriptions and services, with the state their callbacks keep."""
        n = self.n
        STEP_QOS = self.step_qos = step_qos(self.mode)
        self.callbacks = 0           # callbacks run (drain stops at the first spin that ran none)
        self.cpu_at_start = None     # process CPU time at step 0, s
        self._gone_at = -1.0
        self._gone = ()
        self._progress = str(p["progress_file"])
        self._progress_at = -1.0
        self.pub_sensor = [self.create_publisher(JointState, sensor_topic(i, n), STEP_QOS) for i in range(1, n + 1)]
        self.pub_clock = self.create_publisher(Clock, "/clock", CLOCK_QOS)
        self.pub_marker = self.create_publisher(Marker, MARKER_TOPIC, MARKER_QOS)
        # With each marker, the commands that shaped it: one message for all N segments, so a
        # viewer colours the beam without subscribing to N command topics at the full rate.
        self.pub_applied = self.create_publisher(JointState, APPLIED_TOPIC, MARKER_QOS)
        self.pub_run_state = self.create_publisher(String, RUN_STATE_TOPIC, RUN_STATE_QOS)
        # The run's record: the whole arm every step (docs/GRAPH.md "The joint states"), as CDR
        # bytes (arm.wire): rclpy's conversion of 3 x N doubles and N names cost more.
        self.pub_joints = self.create_publisher(JointState, JOINT_STATES_TOPIC, JOINT_STATES_QOS)
        # Who may publish (docs/GRAPH.md): the own sensor writers first in the roster.
        self.core.set_own_publishers({pb.topic_name: own_gid(self, pb.topic_name) for pb in self.pub_sensor})
        self.pub_roster = self.create_publisher(String, ROSTER_TOPIC, ROSTER_QOS)
        self._graph_at = -float("inf")
        self._look = GraphLook(self)
        self.run_state_period = float(p["run_state_period_s"])
        self._run_state = None
        self._run_state_at = None
        self.subs = [self.create_subscription(JointState, command_topic(i, n), lambda b, i=i: self._on_command(i, b),
                                              STEP_QOS, raw=True) for i in range(1, n + 1)]
        self.create_service(Trigger, RESET_SERVICE, self._on_reset)
        self.create_service(Trigger, KICK_SERVICE, self._on_kick)
        # The segments' statuses: the results of segments whose stats files are on other hosts.
        self.segment_status = {}     # segment index -> {"values", "level", "message", "final", "wall"}
        self.final_status_timeout = float(p["final_status_timeout_s"])
        self._ex = None
        self.status_sub = self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_status,
                                                   STATUS_READER_QOS, raw=True)

    def _make_plant(self, p):
        """The plant of parameter ``plant`` (``sim.plant.make_plant``) with its initial shape and environment."""
        n = self.spec.n
        x0 = [float(v) for v in p["x0"]]
        amplitude = float(p["amplitude"]) or None
        env = Environment(gravity=tuple(p["gravity"]), fluid_density=float(p["fluid_density"]),
                          added_mass=float(p["added_mass"]), drag=float(p["drag"]))
        rod = {"elements_per_segment": int(p["elements_per_segment"])} if int(p["elements_per_segment"]) else {}
        if float(p["shear_modulus"]) > 0:
            rod["shear_modulus"] = float(p["shear_modulus"])
        x = None
        if x0 != [0.0]:
            x = np.asarray(x0, dtype=float)
            if x.shape != (2 * n,) or not np.all(np.isfinite(x)):
                raise ParameterError("x0", len(x0), f"must be {2 * n} finite values [w; w_dot]")
        return make_plant(p["plant"], self.spec, self.dt, initial_condition=p["initial_condition"],
                          amplitude=amplitude, x0=x, environment=env, rod=rod)

    @property
    def k(self) -> int:
        """Current step (sim time t_k = k dt)."""
        return self.beam.k

    # -- callbacks --------------------------------------------------------------------------
    def _report(self, notes):
        now = time.monotonic()
        for note in notes:
            if note.kind in ("revived", "roster") or note.kind.startswith("event_"):
                self.get_logger().info(note.text)
            elif note.kind == "rogue":      # once per rogue found or gone: never throttled
                self.get_logger().warning(note.text)
            elif note.kind == "diverged":
                self.get_logger().error(note.text)
            elif self.throttle.allow(note.kind, now):
                self.get_logger().warning(note.text)

    def _on_command(self, i, data):
        self.callbacks += 1
        f = decode_joint_state(data)     # arm.wire: the bytes read directly (rclpy's objects cost more)
        if f is not None:
            notes = self.core.on_command(i, f[3], f[4], f[5], f[6], f[2], f.stamp_ns, time.monotonic())
            if notes:
                self._report(notes)
            return
        try:        # a payload arm.wire does not read exactly: rclpy's reading, as before
            msg = deserialize_message(data, JointState)
        except Exception as e:  # a CDR payload that does not decode must not kill the simulator
            if not self.context.ok():
                return   # the context is shutting down (stop signal): rclpy cannot convert any more
            self._report(self.core.undecodable(i, e))
            return
        self._report(self.core.on_command(i, msg.name, msg.position, msg.velocity, msg.effort, msg.header.frame_id,
                                          stamp_ns(msg.header.stamp), time.monotonic()))

    def _on_status(self, data):
        """Keep each segment's newest ``/diagnostics`` status (a final one is never replaced)."""
        self.callbacks += 1
        try:
            msg = deserialize_message(data, DiagnosticArray)
        except Exception:  # noqa: BLE001  (a payload that does not decode is nobody's result)
            return
        for st in msg.status:
            try:
                i = parse_segment_label(st.hardware_id, self.n)
            except ParameterError:
                continue
            values = {kv.key[:40]: kv.value[:200] for kv in st.values[:32]}
            old = self.segment_status.get(i)
            if old is not None and old["final"]:
                continue
            self.segment_status[i] = {"values": values, "level": st.level[0] if st.level else None,
                                      "message": st.message[:200], "final": values.get("final") == "true",
                                      "wall": time.time()}

    def collect_final_statuses(self) -> list:
        """Spin until every segment alive at the end has sent its final status (bounded).

        Waits for the segments that sent a status during the run and are not declared dead, at most
        ``final_status_timeout_s``; returns the segments still without a final status.
        """
        def awaited():
            dead = self.core.command_steps.dead
            return sorted(i for i, st in self.segment_status.items() if not st["final"] and i not in dead)
        t_end = time.monotonic() + self.final_status_timeout
        while self._ex is not None and awaited() and time.monotonic() < t_end and self.context.ok():
            if not self._spin(self._ex, 0.02):
                break
        return awaited()

    def _on_reset(self, request, response):
        self.beam.queue("reset")
        response.success = True
        response.message = f"state reset to the initial condition at the next step (now step {self.k})"
        return response

    def _on_kick(self, request, response):
        self.beam.queue("kick")
        response.success = True
        b = self.beam
        response.message = (f"kick of {b.kick_amplitude} m/s on segment {b.kick_segment} at the next step "
                            f"(now step {self.k})")
        return response

    # -- stepping ---------------------------------------------------------------------------
    def all_matched(self) -> bool:
        # With the recorder in its own process, /arm/joint_states and /clock have its reader (and
        # with recorder_records = all each sensor two: segment, recorder): matched before step 0,
        # so the bag holds every step.
        rec = self.p["expect_recorder"]
        want = 2 if rec and self.p["recorder_records"] == "all" else 1
        ok = all(pb.get_subscription_count() >= want for pb in self.pub_sensor)
        if rec and (self.pub_clock.get_subscription_count() < 1 or self.pub_joints.get_subscription_count() < 1):
            return False
        return ok

    def publish_step(self):
        """/clock, the N sensors and (every few steps) the marker for the current step k."""
        k, n = self.k, self.n
        sec, nsec = stamp_of_step(k, self.dt_ns)
        # CDR bytes written directly (arm.wire), as rclpy's serializer would write them.
        self.pub_clock.publish(encode_clock(sec, nsec))
        x = self.beam.x.tolist()
        names = self._label_tuples
        # The sensors go out first: every segment waits for its own, everything else can follow.
        for i, pub in enumerate(self.pub_sensor):
            pub.publish(encode_joint_state(sec, nsec, "", names[i], (x[i],), (x[n + i],), ()))
        now = time.monotonic()
        self.core.begin(now)             # real time: step 0's is the tick t0 of the loop's deadlines
        self.rec_pub_wall.append(now)
        self.publish_joint_states(sec, nsec, x)      # after the sensors: on no segment's path
        every = self.marker_every
        mk = self._marker(sec, nsec, x[:n]) if every > 0 and k % every == 0 else None
        if mk is not None:
            self.pub_marker.publish(mk)
            self.pub_applied.publish(self._applied(sec, nsec, x))

    def publish_joint_states(self, sec=None, nsec=None, x=None) -> None:
        """``/arm/joint_states`` of the current step k: w, w_dot at t_k and the u applied over
        [t_k-1, t_k) (nan where none came in; all nan at k = 0), frame ``arm_base``.

        ``sec, nsec`` (the stamp of step k) and ``x`` (the state as a list) when the caller has them.
        """
        n = self.n
        if sec is None:
            sec, nsec = stamp_of_step(self.k, self.dt_ns)
        if x is None:
            x = self.beam.x.tolist()
        self.pub_joints.publish(encode_joint_state(sec, nsec, "arm_base", self._all_labels, x[:n], x[n:],
                                                   self.core.applied()))

    def watch_graph(self, now: float) -> None:
        """Every ``POLL_S``: the command topics' writers to the rogue watch; the roster when it changed."""
        core = self.core
        if now - self._graph_at >= POLL_S:
            self._graph_at = now
            self._report(core.on_graph(self._look(core.watched_topics()), now))
        if core.roster_changed and core.started:
            core.roster_changed = False
            self.pub_roster.publish(String(data=core.roster.text()))

    def publish_run_state(self, text=None, now=None):
        """Publish the run state (``text``; None repeats the current one if its period has passed)."""
        now = time.monotonic() if now is None else now
        if text is None:
            if self._run_state is None or now - self._run_state_at < self.run_state_period:
                return
            text = self._run_state
        self._run_state, self._run_state_at = text, now
        self.pub_run_state.publish(String(data=text))

    def end_run_state(self, rc: int):
        """The final run state, delivered (acknowledged) before the process goes on to exit."""
        st = self.run_status(rc)
        if st == "completed" or (stop_requested() and st.startswith("interrupted")):
            # Stopped by a signal: the run ends here, as at its duration (docs/GRAPH.md, "Run
            # state"); simulator.json and the summary still say "interrupted at step k".
            text = run_state_text("finished", self.k)
        elif rc == 2 and self.core.refused:
            text = run_state_text("aborted", reason=self.refusal_text())
        else:
            text = run_state_text("aborted", reason=st)
        self.publish_run_state(text)
        try:
            # The last sensors too: the recorder must get them before these writers go away.
            for pub in [self.pub_run_state, self.pub_clock, self.pub_joints] + self.pub_sensor:
                pub.wait_for_all_acked(Duration(seconds=2.0))
        except Exception:  # noqa: BLE001  (the context may be shutting down: best effort)
            pass
        try:
            # The segments answer the final run state with their final status (their counters).
            missing = self.collect_final_statuses()
            if missing:
                self.get_logger().warning(f"no final status from segments {missing} within "
                                          f"{self.final_status_timeout:g} s")
        except Exception:  # noqa: BLE001  (best effort: the results are written either way)
            pass
        return text

    def refusal_text(self) -> str:
        i, d = next(iter(sorted(self.core.refused.items())))
        return (f"gain digest mismatch: {self._labels[i - 1]} runs {d}, the simulator host {self.core.gain_digest}"
                f"{f' ({len(self.core.refused)} segments)' if len(self.core.refused) > 1 else ''}")

    def _applied(self, sec, nsec, x):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        m.name = self._labels
        m.position, m.velocity = x[:self.n], x[self.n:]
        m.effort = self.core.applied()
        return m

    def _marker(self, sec, nsec, w):
        mk = Marker()
        mk.header.frame_id = "arm_base"
        mk.header.stamp.sec, mk.header.stamp.nanosec = sec, nsec
        mk.ns = "beam"
        mk.id = 0
        mk.type = Marker.LINE_STRIP
        mk.action = Marker.ADD
        mk.scale.x = float(self.spec.params.D)
        mk.color.r, mk.color.g, mk.color.b, mk.color.a = 0.9, 0.4, 0.1, 1.0
        mk.pose.orientation.w = 1.0
        mk.points = [Point(x=0.0, y=0.0, z=0.0)] + [Point(x=float(px), y=float(wi), z=0.0)
                                                    for px, wi in zip(self.positions, w)]
        return mk

    def progress(self, now) -> None:
        """Once a second, the run's progress to ``progress_file`` (``common.atomic``; no fsync: it
        is a display, rewritten a second later)."""
        if not self._progress or now - self._progress_at < PROGRESS_PERIOD_S:
            return
        self._progress_at = now
        c = self.core
        text = (f'{{"step": {self.k}, "total_steps": {c.total_steps if c.total_steps is not None else "null"}, '
                f'"late_periods": {c.late_ticks}, "overruns": {c.overrun_steps}, '
                f'"fallback_steps": {c.fallback_steps}, "wall": {time.time():.3f}}}')
        try:
            atomic_file(self._progress, lambda f: f.write(text.encode()))
        except OSError:
            self._progress = ""      # a display only: never a reason to stop

    def advance(self, now, overruns: int = 0):
        """Apply the resolved commands of step k and move to k+1 (the core decides); real time: then
        ``overruns`` steps past their ticks with the held commands, and one sensor publication."""
        a = self.core.advance(now, self.gone(now) if self.mode == "realtime" else ())
        try:
            self._check(a)
            for _ in range(overruns):
                # Recorded first: the overrun that ends the run must still have its entry.
                self.rec_pub_wall.append(float("nan"))   # no sensors for an overrun step
                self.publish_joint_states()              # but its state is recorded
                self._check(self.core.overrun(now))
        except (_Stop, _Diverged):
            self.publish_joint_states()                  # the run's last state
            raise
        self.publish_step()

    def _check(self, a):
        if a.notes:
            self._report(a.notes)
        if a.diverged:
            raise _Diverged()
        if a.finished:
            raise _Stop()

    def gone(self, now) -> tuple:
        """Segments whose command writer is no longer matched (left, or its lease expired); looked
        at every 50 ms (N rcl calls), not at every tick."""
        if now - self._gone_at >= 0.05:
            self._gone_at = now
            self._gone = tuple(i for i, s in enumerate(self.subs, 1) if s.get_publisher_count() == 0)
        return self._gone

    def _spin(self, ex, timeout):
        """One spin; False once the run is to end (context shut down, or a stop signal came)."""
        return spin_once(ex, timeout, rclpy.ok,
                         lambda e: self.get_logger().error(f"executor: {e}", throttle_duration_sec=5.0)
                         ) and not stop_requested()

    def run(self, ex) -> int:
        """Handshake, then step until the duration is reached. Returns the exit status."""
        self._ex = ex
        status = self._wait_for_segments(ex)
        if status is not None:
            return status
        self._start_run()
        try:
            if self.mode == "lockstep":
                self._loop_lockstep(ex)
            else:
                self._loop_realtime(ex)
        except _Stop:
            pass
        except _Diverged:
            return 1
        return 0

    def _wait_for_segments(self, ex):
        """The handshake: None once every segment is ready and matched, else the exit status (0: shut down)."""
        t_wait = time.monotonic()
        last_log = t_wait
        start_timeout = float(self.p["start_timeout_s"])
        self.publish_run_state(run_state_text("starting"))
        while self._spin(ex, 0.02):
            now = time.monotonic()
            self.publish_run_state(now=now)
            if self.core.refused:
                self.get_logger().error(f"refused: {self.refusal_text()}")
                return 2
            if self.core.all_ready() and self.all_matched():
                break
            if now - last_log > 2.0:
                last_log = now
                self.get_logger().info(f"waiting for segments: {self.n - len(self.core.not_ready())} of {self.n} ready")
            if now - t_wait > start_timeout:
                late = self.core.not_ready()
                seen = ", ".join(f"{i}: {self.pub_sensor[i - 1].get_subscription_count()}/"
                                 f"{self.subs[i - 1].get_publisher_count()}" for i in late)
                self.get_logger().error(f"segments {late} not ready after {start_timeout} s (their sensor readers/"
                                        f"command writers matched here: {seen})")
                return 3
        else:
            return 0
        return None

    def _start_run(self):
        """Every segment ready: start the watch, say so, publish the first step."""
        self.t_ready_wall = time.time()
        self.get_logger().info(f"all {self.n} segments ready: starting ({self.mode}, dt = {self.dt} s)")
        self.core.start_watch()
        self.watch_graph(time.monotonic())
        self.publish_run_state(run_state_text("running"))
        if self.out is not None:
            write_json_atomic(self.out / "started.json", {"t_ready_wall": self.t_ready_wall, "pid": os.getpid()})
        self.cpu_at_start = time.process_time()
        self.publish_step()
        self.t_first_step_wall = time.time()

    def _loop_lockstep(self, ex):
        """Step as soon as every command of the step is in (or its wait timed out)."""
        core = self.core
        while rclpy.ok() and not stop_requested():
            if core.command_steps.complete():
                self.advance(time.monotonic())
                continue
            if not self._spin(ex, 0.01):
                break
            now = time.monotonic()
            # About N + 1 spins per step: the periodic work is due only now and then.
            if now - self._run_state_at >= self.run_state_period:
                self.publish_run_state(now=now)
            self.watch_graph(now)
            if now - self._progress_at >= PROGRESS_PERIOD_S:
                self.progress(now)
            if core.timed_out(now):
                drain(ex, 3 * self.n + 8, rclpy.ok, lambda: self.callbacks)   # what is queued first
                now = time.monotonic()
            if core.due(now):
                self.advance(now)

    def _loop_realtime(self, ex):
        """Step on the clock: ticks on absolute deadlines t0 + j dt (docs/GRAPH.md, "Real time")."""
        t0 = self.rec_pub_wall[0]
        dt = self.dt
        count = lambda: self.callbacks    # noqa: E731
        while rclpy.ok() and not stop_requested():
            tick = t0 + (self.k + 1) * dt
            now = time.monotonic()
            if now - self._run_state_at >= self.run_state_period:
                self.publish_run_state(now=now)
                self.progress(now)
            # The graph look in the slack before a tick when there is one; a simulator that
            # is behind (no slack) still looks, once per two poll periods.
            if tick - now > 0.003 or now - self._graph_at >= 2 * POLL_S:
                self.watch_graph(now)
                now = time.monotonic()
            if now >= tick:
                if not self.core.command_steps.complete():
                    drain(ex, 3 * self.n + 8, rclpy.ok, count)   # take what is already queued
                    now = time.monotonic()
                # More than half a period late: the ticks already past are overruns.
                reached = int(round((now - t0) / dt))
                self.advance(now, max(0, reached - self.k - 1) if now - tick > 0.5 * dt else 0)
                continue
            if not self._spin(ex, tick - now):
                break

    # -- results ----------------------------------------------------------------------------
    def write_results(self, status: int):
        if self.out is None:
            return
        n = self.n
        K = self.beam.steps
        arrays = dict(self.beam.arrays(self.dt), rows=self.core.rows(), overrun=self.core.overruns(),
                      pub_wall=np.array(self.rec_pub_wall[:K + 1]),
                      model=np.array(self.spec.canonical()), dt=np.array(self.dt))
        if self.mode == "realtime":
            # Each command's switch time and raw arrival after its step's tick (docs/FORMATS.md).
            arrays.update(switch=self.core.switches()[:K], arrival=self.core.arrivals()[:K])
        atomic_file(self.out / "run.npz", lambda f: np.savez(f, **arrays))
        write_json_atomic(self.out / "simulator.json", {
            "status": status, "run_status": self.run_status(status), "mode": self.mode, "n": n, "dt": self.dt,
            "steps": K,
            "model_hash": self.spec.hash, "gains_dir": str(self.p["gains_dir"]), "plant": self.plant.record(),
            "plant_first_step_s": getattr(self.plant, "first_step_s", None),
            "t_start_wall": self.t_start_wall, "t_ready_wall": self.t_ready_wall,
            "t_first_step_wall": self.t_first_step_wall, "t_end_wall": time.time(),
            **self.core.counters(),
            # CPU of the whole process (its DDS threads too) from step 0 on, from its own clock.
            "cpu_s": None if self.cpu_at_start is None else time.process_time() - self.cpu_at_start,
            "segment_status": {str(i): st for i, st in sorted(self.segment_status.items())},
        })

    def run_status(self, rc: int) -> str:
        return self.core.run_status(rc)


def _finish(run) -> None:
    """The end of the run: its final run state, then the results (each step guarded)."""
    node = run.node
    try:
        if node.context.ok():
            node.end_run_state(run.rc)
    except Exception:  # noqa: BLE001  (the end of the run must still write its results)
        traceback.print_exc()
    try:
        node.write_results(run.rc)
    except Exception:  # noqa: BLE001
        traceback.print_exc()
        run.rc = run.rc or 1


def main(argv=None) -> int:
    """Entry point of ``beam_simulator``: 0 done or stopped, 1 diverged or crashed, 2 refused
    parameters, 3 segments never ready."""
    # SIGINT and SIGTERM shut the context down instead of raising: the run loop then ends at a
    # step boundary (a KeyboardInterrupt could surface in the middle of a step).
    # A stop signal ends the loop at a step boundary with the context still up, so that the final
    # run state still goes out (segments on other hosts end on it, not on "simulator host lost");
    # the context goes down GRACE_S later or at a second signal (the spawner's SIGTERM).
    return run_node(BeamSimulator, lambda run: run.node.run(run.ex), args=sys.argv if argv is None else argv,
                    executor=lambda node: node.p["executor"], finish=_finish,
                    stop_signals=(signal.SIGINT, signal.SIGTERM), graceful_s=GRACE_S)


if __name__ == "__main__":
    sys.exit(main())
