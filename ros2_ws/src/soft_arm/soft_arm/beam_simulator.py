"""Beam simulator node: stands in for the physical arm.

Integrates the semi-discrete beam with the exact zero-order hold of ``sim.simulate.zoh`` at the
control period of the gains, publishes every segment's ``segment_NN/sensor`` and ``/clock``,
collects the N ``segment_NN/command`` topics, and publishes the beam shape as a
visualization_msgs/Marker line strip. Refuses gains whose model hash differs from its own model.

Modes: ``lockstep`` (default) steps from t_k to t_k+1 only when all N commands stamped t_k are in
(so the distributed run is the offline discrete closed loop); ``realtime`` steps at wall-clock
rate and reuses a late command (or applies zero past the timeout). Services (std_srvs/Trigger):
``beam_simulator/reset`` (back to the initial condition; sim time keeps running) and
``beam_simulator/kick`` (adds ``kick_amplitude`` m/s to segment ``kick_segment``'s velocity).

At exit (end of ``duration``, SIGINT or SIGTERM) it writes ``run.npz`` and ``simulator.json`` to
``out_dir`` and closes the rosbag2/MCAP bag, so an interrupted run still leaves complete files.
"""

from __future__ import annotations

from soft_arm import runtime  # noqa: F401  (pins BLAS before numpy loads)

import math  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
import rclpy.executors  # noqa: E402
from geometry_msgs.msg import Point  # noqa: E402
from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from arm.lockstep import CommandSteps  # noqa: E402
from arm.messages import dt_ns_of_rate, is_ready, parse, stamp_of_step  # noqa: E402
from arm.names import (KICK_SERVICE, MARKER_TOPIC, NAMESPACE, RESET_SERVICE, SIMULATOR_NODE,  # noqa: E402
                       command_topic, segment_label, sensor_topic, state_topic)
from sim.beam import node_positions, state_space  # noqa: E402
from sim.errors import MessageError, ModelMismatchError, ParameterError, SoftArmError  # noqa: E402
from sim.atomic import atomic_file  # noqa: E402
from sim.params import BeamParams, ModelSpec  # noqa: E402
from sim.simulate import paper_initial_condition, zoh  # noqa: E402
from sim.stepper import BeamStepper  # noqa: E402
from synthesis.gains import read_gain_dir  # noqa: E402

from soft_arm.qos import CLOCK_QOS, MARKER_QOS, STEP_QOS  # noqa: E402
from soft_arm.runtime import drain, make_executor, spin_once, stamp_ns, teardown, write_json_atomic  # noqa: E402

__all__ = ["BeamSimulator", "main", "PARAMS"]

_TABLE_I = BeamParams()

#: name -> (default, description). Model parameters use sim.params names and SI units.
PARAMS = {
    "gains_dir": ("", "gain directory (K.npz, segment_NN.yaml); its model hash must equal this model's"),
    "n_segments": (40, "number of segments N"),
    "bc": ("paper", "boundary conditions: paper | clamped"),
    "damping": (0.0, "structural damping (Kelvin-Voigt tau in s, or modal zeta)"),
    "damping_model": ("kelvin_voigt", "kelvin_voigt | modal"),
    "E": (_TABLE_I.E, "Young's modulus, Pa"),
    "rho": (_TABLE_I.rho, "density, kg/m^3"),
    "D": (_TABLE_I.D, "diameter, m"),
    "L": (_TABLE_I.L, "length, m"),
    "A_c": (_TABLE_I.A_c, "cross-section area, m^2"),
    "I": (_TABLE_I.I, "area moment of inertia, m^4"),
    "mode": ("lockstep", "lockstep | realtime"),
    "duration": (20.0, "sim time to run, s (0: until stopped)"),
    "command_timeout_s": (0.5, "wall time a command may be missing before the segment gets zero, s"),
    "start_timeout_s": (120.0, "wall time to wait for all N segments to be ready, s"),
    "initial_condition": ("paper", "paper (eq. 14) | zero; overridden by x0"),
    "x0": ([0.0], "initial state [w (m); w_dot (m/s)], 2N values; [0.0] for initial_condition"),
    "kick_segment": (0, "segment the kick service pushes (0: the tip, N)"),
    "kick_amplitude": (0.1, "velocity the kick service adds, m/s"),
    "marker_every": (10, "publish the beam marker every this many steps"),
    "out_dir": ("", "directory for run.npz, simulator.json and the bag ('' for none)"),
    "record_bag": (True, "write the rosbag2/MCAP bag out_dir/bag (sensor, state, command, /clock, marker)"),
    "executor": ("events", "events | single"),
}


class _Stop(Exception):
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
        for k, (default, desc) in PARAMS.items():
            self.declare_parameter(k, default, ParameterDescriptor(description=desc, read_only=True))
        p = {k: self.get_parameter(k).value for k in PARAMS}
        self.p = p
        beam = BeamParams(**{k: float(p[k]) for k in ("E", "rho", "D", "L", "A_c", "I")})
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
        if self.mode not in ("lockstep", "realtime"):
            raise ParameterError("mode", self.mode, "must be lockstep or realtime")
        self.timeout = float(p["command_timeout_s"])
        dur = float(p["duration"])
        if not math.isfinite(dur) or dur < 0:
            raise ParameterError("duration", dur, "must be a finite number >= 0 (s)")
        self.total_steps = int(round(dur / self.dt)) if dur > 0 else None
        A, B, _, _ = state_space(self.spec)
        kick_segment = int(p["kick_segment"]) or n
        if not 1 <= kick_segment <= n:
            raise ParameterError("kick_segment", kick_segment, f"must be in [1, {n}] (0: the tip)")
        self.beam = BeamStepper(*zoh(A, B, self.dt), self._initial_state(p), kick_segment, float(p["kick_amplitude"]))
        self.positions = node_positions(self.spec)
        self.marker_every = int(p["marker_every"])
        self._labels = [segment_label(i, n) for i in range(1, n + 1)]
        self.cs = CommandSteps(n)
        self.malformed = Counter()
        self.pending_revive = set()
        self.started = False
        self._last_warn = {}

        self.pub_sensor = [self.create_publisher(JointState, sensor_topic(i, n), STEP_QOS) for i in range(1, n + 1)]
        self.pub_clock = self.create_publisher(Clock, "/clock", CLOCK_QOS)
        self.pub_marker = self.create_publisher(Marker, MARKER_TOPIC, MARKER_QOS)
        self.subs = [self.create_subscription(JointState, command_topic(i, n), lambda b, i=i: self._on_command(i, b),
                                              STEP_QOS, raw=True) for i in range(1, n + 1)]
        self.create_service(Trigger, RESET_SERVICE, self._on_reset)
        self.create_service(Trigger, KICK_SERVICE, self._on_kick)

        self.rec_pub_wall = []       # wall time the sensors of each step went out (x, u: self.beam)
        self.t_ready_wall = None
        self.t_first_step_wall = None
        self.t_start_wall = time.time()
        self._sensor = JointState()
        self._sensor.effort = []

        # The bag last: nothing after its opening can fail and leave it unclosed.
        self.out = Path(p["out_dir"]) if p["out_dir"] else None
        self.bag = None
        self._bag_pending = []       # (topic, CDR bytes, t_ns) not yet written; see _bag_write
        self.state_subs = []
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            if p["record_bag"]:
                try:
                    self._open_bag()
                except BaseException:
                    # e.g. an RCLError once a stop signal has shut the context down: main()
                    # never gets this node to close its bag, so close it here (a valid bag
                    # with no messages)
                    if self.bag is not None:
                        self.bag.close()
                    raise

    def _initial_state(self, p):
        n = self.spec.n
        x0 = [float(v) for v in p["x0"]]
        if x0 != [0.0]:
            x = np.asarray(x0, dtype=float)
            if x.shape != (2 * n,) or not np.all(np.isfinite(x)):
                raise ParameterError("x0", len(x0), f"must be {2 * n} finite values [w; w_dot]")
            return x
        ic = p["initial_condition"]
        if ic == "paper":
            return paper_initial_condition(self.spec)
        if ic == "zero":
            return np.zeros(2 * n)
        raise ParameterError("initial_condition", ic, "must be paper or zero (or give x0)")

    @property
    def k(self) -> int:
        """Current step (sim time t_k = k dt)."""
        return self.beam.k

    # -- bag --------------------------------------------------------------------------------
    def _open_bag(self):
        from ros2lite.bag import BagWriter, qos_profiles_yaml
        n = self.n
        # zstd (rosbag2's MCAP default) compresses a 1 MB chunk in a few ms, which shows up as late
        # periods in real time; lz4 is several times cheaper.
        self.bag = BagWriter(self.out / "bag", compression="zstd" if self.mode == "lockstep" else "lz4",
                             custom_data={"model_hash": self.spec.hash, "mode": self.mode,
                                          "gains_dir": str(self.p["gains_dir"])})
        q = qos_profiles_yaml(STEP_QOS)
        for i in range(1, n + 1):
            for t in (sensor_topic(i, n), state_topic(i, n), command_topic(i, n)):
                self.bag.add_topic(f"{NAMESPACE}/{t}", "sensor_msgs/msg/JointState", q)
        self.bag.add_topic("/clock", "rosgraph_msgs/msg/Clock", qos_profiles_yaml(CLOCK_QOS))
        self.bag.add_topic(f"{NAMESPACE}/{MARKER_TOPIC}", "visualization_msgs/msg/Marker", qos_profiles_yaml(MARKER_QOS))
        # The states go to the neighbours only; one raw (undeserialised) subscription each puts them in the bag.
        self._state_names = [f"{NAMESPACE}/{state_topic(i, n)}" for i in range(1, n + 1)]
        self._cmd_names = [f"{NAMESPACE}/{command_topic(i, n)}" for i in range(1, n + 1)]
        self._sensor_names = [f"{NAMESPACE}/{sensor_topic(i, n)}" for i in range(1, n + 1)]
        self.state_subs = [self.create_subscription(JointState, state_topic(i, n),
                                                    lambda b, i=i: self._bag_write(self._state_names[i - 1], b),
                                                    STEP_QOS, raw=True) for i in range(1, n + 1)]

    def _bag_write(self, topic, data, t_ns=None):
        # Commands and state copies arrive while the segments wait for the step to resolve: only
        # queue them here, and write them after the next sensors are out (flush_bag), so that the
        # bag's cost overlaps the segments' work instead of lengthening every step.
        if self.bag is not None:
            self._bag_pending.append((topic, data, self.k * self.dt_ns if t_ns is None else t_ns))

    def flush_bag(self):
        """Write the queued command and state copies to the bag (in arrival order)."""
        if self._bag_pending and self.bag is not None and not self.bag.closed:
            w = self.bag.write
            for topic, data, t_ns in self._bag_pending:
                w(topic, data, t_ns)
        self._bag_pending.clear()

    # -- callbacks --------------------------------------------------------------------------
    def _warn(self, kind, text, every=5.0):
        now = time.monotonic()
        if now - self._last_warn.get(kind, -math.inf) >= every:
            self._last_warn[kind] = now
            self.get_logger().warning(text)

    def _on_command(self, i, data):
        self._bag_write(self._cmd_names[i - 1] if self.bag is not None else None, data)
        try:
            msg = deserialize_message(data, JointState)
        except Exception as e:  # a CDR payload that does not decode must not kill the simulator
            self.malformed["decode"] += 1
            self._warn("malformed", f"undecodable command on segment {i}: {e}")
            return
        if is_ready("command", msg.header.frame_id, msg.position, msg.velocity, msg.effort):
            if not self.started:
                self.cs.on_ready(i)
            return
        try:
            r = parse("command", msg.name, msg.position, msg.velocity, msg.effort, stamp_ns(msg.header.stamp),
                      n=self.n, dt_ns=self.dt_ns, expected=i)
        except MessageError as e:
            self.malformed[e.reason] += 1
            self._warn("malformed", f"dropped malformed command on segment {i}: {e.detail} "
                       f"(malformed so far: {dict(self.malformed)})")
            return
        was_dead = i in self.cs.dead
        if not self.cs.on_command(i, r.step, r.u, time.monotonic()):
            self._warn("order", f"dropped command of segment {i} for step {r.step} (current {self.cs.step})")
            # A segment that was declared dead (e.g. restarted) is waited for again once it has caught
            # up to within one step; waiting for it earlier would only run into the timeout again.
            if was_dead and self.cs.step is not None and r.step >= self.cs.step - 1:
                self.pending_revive.add(i)
        elif was_dead:
            self.get_logger().info(f"segment {i} is back at step {r.step}")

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
        ok = all(pb.get_subscription_count() >= 1 for pb in self.pub_sensor)
        return ok and all(s.get_publisher_count() >= 1 for s in self.state_subs)

    def publish_step(self):
        """/clock, the N sensors and (every few steps) the marker for the current step k."""
        k, n = self.k, self.n
        sec, nsec = stamp_of_step(k, self.dt_ns)
        t_ns = k * self.dt_ns
        c = Clock()
        c.clock.sec, c.clock.nanosec = sec, nsec
        self.pub_clock.publish(c)
        m = self._sensor
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        x = self.beam.x.tolist()
        sensors = []
        # The sensors go out first: every segment waits for its own, everything else can follow.
        for i in range(n):
            m.name = [self._labels[i]]
            m.position = [x[i]]
            m.velocity = [x[n + i]]
            data = serialize_message(m)
            self.pub_sensor[i].publish(data)
            sensors.append(data)
        self.cs.begin(k, time.monotonic())
        self.rec_pub_wall.append(time.monotonic())
        every = self.marker_every
        mk = self._marker(sec, nsec, x[:n]) if every > 0 and k % every == 0 else None
        if mk is not None:
            self.pub_marker.publish(mk)
        if self.bag is not None:
            # Step k-1's commands and states first, so the bag stays in time order.
            self.flush_bag()
            self.bag.write("/clock", serialize_message(c), t_ns)
            for i in range(n):
                self.bag.write(self._sensor_names[i], sensors[i], t_ns)
            if mk is not None:
                self.bag.write(f"{NAMESPACE}/{MARKER_TOPIC}", serialize_message(mk), t_ns)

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

    def advance(self, now):
        """Apply the resolved commands of step k and move to k+1."""
        out = self.cs.resolve(now, self.timeout, reuse_last=(self.mode == "realtime"))
        if out.missing:
            self._warn("missing", f"step {self.k}: no command from segment(s) {list(out.missing)} "
                       f"within {self.timeout} s: applying zero")
        for ev in self.beam.step(out.u, len(out.late), len(out.missing), now):
            self.get_logger().info(f"{ev} applied at step {self.k}")
        if self.total_steps is not None and self.k >= self.total_steps:
            raise _Stop()
        for i in self.pending_revive:
            self.cs.revive(i)
        self.pending_revive.clear()
        self.publish_step()

    def _spin(self, ex, timeout):
        return spin_once(ex, timeout, rclpy.ok,
                         lambda e: self.get_logger().error(f"executor: {e}", throttle_duration_sec=5.0))

    def run(self, ex) -> int:
        """Handshake, then step until the duration is reached. Returns the exit status."""
        t_wait = time.monotonic()
        last_log = t_wait
        start_timeout = float(self.p["start_timeout_s"])
        while self._spin(ex, 0.02):
            now = time.monotonic()
            if len(self.cs.ready) == self.n and self.all_matched():
                break
            if now - last_log > 2.0:
                last_log = now
                self.get_logger().info(f"waiting for segments: {len(self.cs.ready)} of {self.n} ready")
            if now - t_wait > start_timeout:
                missing = [i for i in range(1, self.n + 1) if i not in self.cs.ready]
                self.get_logger().error(f"segments {missing} not ready after {start_timeout} s")
                return 3
        else:
            return 0
        self.t_ready_wall = time.time()
        self.get_logger().info(f"all {self.n} segments ready: starting ({self.mode}, dt = {self.dt} s)")
        self.started = True
        if self.out is not None:
            write_json_atomic(self.out / "started.json", {"t_ready_wall": self.t_ready_wall, "pid": os.getpid()})
        self.publish_step()
        self.t_first_step_wall = time.time()
        try:
            if self.mode == "lockstep":
                while rclpy.ok():
                    if self.cs.complete():
                        self.advance(time.monotonic())
                        continue
                    if not self._spin(ex, 0.01):
                        break
                    now = time.monotonic()
                    if not self.cs.complete() and now - self.cs.step_started >= self.timeout:
                        drain(ex, 3 * self.n + 8, rclpy.ok)
                        now = time.monotonic()
                    if self.cs.complete() or now - self.cs.step_started >= self.timeout:
                        self.advance(now)
            else:
                t0 = time.monotonic()
                while rclpy.ok():
                    tick = t0 + (self.k + 1) * self.dt
                    now = time.monotonic()
                    if now >= tick:
                        if not self.cs.complete():
                            drain(ex, 3 * self.n + 8, rclpy.ok)   # take what is already queued
                        self.advance(time.monotonic())
                        continue
                    if not self._spin(ex, tick - now):
                        break
        except _Stop:
            pass
        return 0

    # -- results ----------------------------------------------------------------------------
    def write_results(self, status: int):
        if self.out is None:
            return
        self.flush_bag()
        n = self.n
        K = self.beam.steps
        arrays = dict(self.beam.arrays(self.dt), pub_wall=np.array(self.rec_pub_wall[:K + 1]),
                      model=np.array(self.spec.canonical()), dt=np.array(self.dt))
        atomic_file(self.out / "run.npz", lambda f: np.savez(f, **arrays))
        write_json_atomic(self.out / "simulator.json", {
            "status": status, "mode": self.mode, "n": n, "dt": self.dt, "steps": K,
            "model_hash": self.spec.hash, "gains_dir": str(self.p["gains_dir"]),
            "t_start_wall": self.t_start_wall, "t_ready_wall": self.t_ready_wall,
            "t_first_step_wall": self.t_first_step_wall, "t_end_wall": time.time(),
            "malformed": dict(self.malformed), "dropped": dict(self.cs.drops),
            "late": {str(k): v for k, v in self.cs.late.items()},
            "missing": {str(k): v for k, v in self.cs.missing.items()},
            "deaths": {str(k): v for k, v in self.cs.deaths.items()},
            # A late period: at least one command was not in at the tick (reused or zero).
            "late_periods": self.beam.late_periods(),
            "missing_periods": self.beam.missing_periods(),
            "events": [list(e) for e in self.beam.events],
            "bag_messages": self.bag.message_count if self.bag is not None else 0,
        })

    def close_bag(self):
        if self.bag is not None:
            self.flush_bag()
            self.bag.close()


def _on_stop_signal(*_):
    try:
        rclpy.try_shutdown()
    except Exception:  # noqa: BLE001  (already shut down by the other stop signal a moment earlier)
        pass


def main(argv=None) -> int:
    """Entry point of ``beam_simulator``: 0 done, 2 refused parameters, 3 segments never ready."""
    argv = sys.argv if argv is None else argv
    rclpy.init(args=argv)
    # SIGINT and SIGTERM shut the context down instead of raising: the run loop then ends at a
    # step boundary, so the bag never holds a step's /clock without all of its sensors (a
    # KeyboardInterrupt could surface between two of a step's bag writes). Results and bag are
    # written before exit.
    signal.signal(signal.SIGINT, _on_stop_signal)
    signal.signal(signal.SIGTERM, _on_stop_signal)
    node = None
    rc = 0
    try:
        try:
            node = BeamSimulator()
        except (SoftArmError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            rc = 2
            return rc
        ex = make_executor(node.p["executor"])
        ex.add_node(node)
        try:
            rc = node.run(ex)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            rc = 0
        return rc
    finally:
        if node is not None:
            try:
                node.write_results(rc)
            finally:
                node.close_bag()
        teardown([node] if node is not None else [], rc)


if __name__ == "__main__":
    sys.exit(main())
