"""Recorder node ``/arm/recorder``: the arm's own ``ros2 bag record`` (rosbag2/MCAP).

    python -m soft_arm.recorder --n 10 --out DIR [--record aggregate|all] [--from-start] [--compression lz4]
        [--ros-args ...]

Subscribes (raw CDR, undeserialised) to the topics of ``record`` (``arm.recorder_core.recorded_topics``:
by default ``/arm/joint_states``, ``/clock``, ``/diagnostics``, the run state, the roster and the
beam marker; ``all`` adds every segment's sensor, state and command and the applied commands) and
writes them with ``rosio.writer.BagWriter`` to ``DIR/bag``. Log time = sim time: the header stamp
of a stamped message (read from its CDR bytes), the newest ``/clock`` for the others. Counts the
gaps of ``/arm/joint_states`` from its step stamps, of the other topics from the publication
sequence numbers of rclpy's message info (``arm.recorder_core``), and writes them to
``DIR/recorder.json`` at exit. Ends (bag closed) when the run state says finished
(exit 0) or aborted (exit 4), when the simulator host is lost (exit 5), or on SIGINT/SIGTERM (0).
Started by the spawner on the plan's recorder host (one-host runs too); standalone on any
machine of the graph.
"""

from __future__ import annotations

import argparse
import math
import signal
import struct
import sys
import time
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.utilities import remove_ros_args
from rosio.interfaces import get_interface
from rosio.metadata import qos_profiles_yaml
from rosio.writer import BagWriter
from std_msgs.msg import String

from arm.messages import dt_ns_of_rate, parse_run_state
from arm.names import DIAGNOSTICS_TOPIC, NAMESPACE, RECORDER_NODE, RUN_STATE_TOPIC
from arm.node_params import RECORDER_PARAMS
from arm.recorder_core import STEP_TOPIC, GapCounter, recorded_topics
from common.atomic import write_json_atomic
from common.errors import SoftArmError

from soft_arm.qos import (CLOCK_QOS, DIAGNOSTICS_QOS, JOINT_STATES_QOS, MARKER_QOS, ROSTER_QOS, RUN_STATE_QOS,
                          STEP_QOS)
from soft_arm.runtime import declare_from_schema, run_node, spin_once

__all__ = ["Recorder", "main"]

#: Reader history of every recorded topic (a few seconds of steps at 100 Hz).
RECORDER_DEPTH = 1000
_STAMP = struct.Struct("<iI")     # builtin_interfaces/Time right after the 4-byte CDR header
#: The writers' profile of each kind of recorded topic (``arm.recorder_core.recorded_topics``).
_QOS = {"joint_states": JOINT_STATES_QOS, "clock": CLOCK_QOS, "marker": MARKER_QOS, "diagnostics": DIAGNOSTICS_QOS,
        "run_state": RUN_STATE_QOS, "roster": ROSTER_QOS, "step": STEP_QOS}


def _stamp_ns(data: bytes):
    """The header stamp (or Clock value) of a CDR message whose first field is a Time, ns."""
    try:
        sec, nsec = _STAMP.unpack_from(data, 4)
    except struct.error:
        return None
    return sec * 1_000_000_000 + nsec


class Recorder(Node):
    """The recorder (see the module docstring)."""

    def __init__(self, *, context=None):
        super().__init__(RECORDER_NODE, namespace=NAMESPACE, context=context)
        p = declare_from_schema(self, RECORDER_PARAMS)
        self.p = p
        n = self.n = int(p["n_segments"])
        if not p["out_dir"]:
            raise SoftArmError(f"{self.get_fully_qualified_name()}: out_dir='': the recorder needs a directory")
        self.out = Path(p["out_dir"])
        self.out.mkdir(parents=True, exist_ok=True)
        self.bag = BagWriter(self.out / "bag", compression=p["compression"] if p["compression"] != "none" else "none",
                             custom_data={"recorder": f"{NAMESPACE}/{RECORDER_NODE}", "n": str(n)})
        self.record = str(p["record"])
        rate = float(p["control_rate_hz"])
        self.dt_ns = dt_ns_of_rate(rate) if rate > 0 else None     # None: from the stamps (gcd)
        topics = [(name, get_interface(type_name), type_name, _QOS[kind], stamped)
                  for name, type_name, kind, stamped in recorded_topics(n, self.record)]
        self.n_topics = len(topics)
        volatile = {t for t, _, _, q, _ in topics if q.durability == DurabilityPolicy.VOLATILE}
        self.gaps = GapCounter(from_start=volatile if p["count_from_start"] else False,
                               single_writer={t for t, *_ in topics if t not in (DIAGNOSTICS_TOPIC, STEP_TOPIC)},
                               latest_only={t for t, _, _, q, _ in topics if q.depth == 1})
        self.step_stamps = []        # stamps of /arm/joint_states, ns: its gaps are counted at close
        self.clock_ns = 0
        self.cpu_at_start = None     # process CPU time at the first /clock (step 0), s
        self.run_end = None          # (exit status, line)
        self.run_phase = None
        self._alive_at = None
        self._t0 = time.monotonic()
        self.subs = []
        self._takers = []
        for name, typ, type_name, qos, has_stamp in topics:
            self.bag.add_topic(name, type_name, qos_profiles_yaml(qos))
            # The writers' QoS, with a deep reader history: a burst the recorder has not taken yet
            # waits in its queue instead of being overwritten (depth is not part of QoS matching).
            deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORDER_DEPTH, reliability=qos.reliability,
                              durability=qos.durability)
            def cb(data, info, name=name, st=has_stamp):
                self._on(name, data, info, st)
            self.subs.append(self.create_subscription(typ, name, cb, deep, raw=True))
            self._takers.append((self.subs[-1], cb))
        self._run_state_topic = f"{NAMESPACE}/{RUN_STATE_TOPIC}"

    def _on(self, topic, data, info, has_stamp):
        t = _stamp_ns(data) if has_stamp else None
        if topic == "/clock" and t is not None:
            if self.cpu_at_start is None:
                self.cpu_at_start = time.process_time()
            self.clock_ns = max(self.clock_ns, t)
            self._alive_at = time.monotonic()
        if topic == STEP_TOPIC:
            if t is not None:
                self.step_stamps.append(t)
            self.bag.write(topic, data, self.clock_ns if t is None else t)
            return
        lost = self.gaps.on_sample(topic, info.get("publication_sequence_number") if isinstance(info, dict) else None)
        if lost:
            self.get_logger().warning(f"{topic}: {lost} sample(s) lost before sequence number "
                                      f"{info.get('publication_sequence_number')}", throttle_duration_sec=5.0)
        self.bag.write(topic, data, self.clock_ns if t is None else t)
        if topic == self._run_state_topic:
            # Parsed from the recorded bytes: one reader per topic (a second reader on the run
            # state was seen never to match in discovery-server mode).
            try:
                self._on_run_state(deserialize_message(data, String))
            except Exception:  # noqa: BLE001  (a malformed run state is recorded, not fatal)
                pass

    def sweep(self) -> int:
        """Take every queued sample of every recorded topic directly; returns how many.

        The executor dispatches one callback per ``spin_once`` at a cost of tens of microseconds
        each, which at 3N samples per step fell behind the graph here; a sweep of direct takes
        after each wake-up keeps up, and the executor is left to do the waiting.
        """
        took = 0
        for sub, cb in self._takers:
            while True:
                with sub.handle:
                    r = sub.handle.take_message(sub.msg_type, sub.raw)
                if r is None:
                    break
                cb(r[0], r[1])
                took += 1
        return took

    def _on_run_state(self, msg):
        self._alive_at = time.monotonic()
        phase, detail = parse_run_state(msg.data)
        self.run_phase = phase
        if not self.p["stop_at_run_end"] or self.run_end is not None:
            return
        if phase == "finished":
            self.run_end = (0, f"run finished at step {detail}")
        elif phase == "aborted":
            self.run_end = (4, f"run aborted: {detail}")

    def check_host(self, now: float):
        if self.run_end is None:
            if self._alive_at is None:
                t = float(self.p["run_start_timeout_s"])
                if t > 0 and now - self._t0 > t:
                    self.run_end = (5, f"simulator host lost: no run state within {t:g} s")
            elif now - self._alive_at > float(self.p["host_lost_timeout_s"]):
                self.run_end = (5, f"simulator host lost: no /clock and no run state for "
                                   f"{float(self.p['host_lost_timeout_s']):g} s")
        return self.run_end

    def count_step_gaps(self) -> None:
        """The gaps of ``/arm/joint_states`` from its step stamps (in arrival order), and the steps
        missing after the last one received when the run finished at a known step."""
        stamps = self.step_stamps
        dt = self.dt_ns
        if dt is None and stamps:
            # Stamps are k dt_ns: the gcd of the differences is dt_ns once two consecutive steps are in.
            dt = 0
            for a, b in zip(stamps, stamps[1:]):
                dt = math.gcd(dt, abs(b - a))
            dt = dt or None
        lost = 0
        for t in stamps:
            k = t // dt if dt else 0
            lost += self.gaps.on_step(STEP_TOPIC, k)
        self.step_stamps = []
        end = self.run_end[1] if self.run_end else ""
        if self.run_end is not None and self.run_end[0] == 0 and end.startswith("run finished at step "):
            lost += self.gaps.expect_last(STEP_TOPIC, int(end.rsplit(" ", 1)[1]))
        if lost:
            self.get_logger().warning(f"{STEP_TOPIC}: {lost} step(s) not received")

    def close(self, status: int):
        if not self.bag.closed:
            self.bag.close()
        self.count_step_gaps()
        write_json_atomic(self.out / "recorder.json", {
            **self.gaps.report(), "record": self.record, "status": status,
            "run_end": self.run_end[1] if self.run_end else "",
            "bag": str(self.out / "bag"), "bag_messages": self.bag.message_count,
            # CPU of the whole process from step 0 on, from its own clock (summary: per step).
            "cpu_s": None if self.cpu_at_start is None else time.process_time() - self.cpu_at_start})


#: Period of the recorder's batched takes, s: each sweep takes all that queued meanwhile.
POLL_S = 0.01
#: Period of the executor turns that serve the node's own services (parameters), s.
SERVICE_S = 0.1


def _spin(run) -> int:
    """Batched takes: a sweep of every reader every ``POLL_S`` (the readers' histories hold what
    arrives meanwhile) instead of a wake-up per sample; the SingleThreadedExecutor rebuilds its
    wait set at every turn, which cost more than the samples themselves (BENCHMARKS.md, "What
    the bag costs a lockstep run"). An executor turn every ``SERVICE_S`` serves the parameter
    services."""
    node, ex = run.node, run.ex
    log = node.get_logger()
    log.info(f"recording {node.n_topics} topics ({node.record}) to {node.out / 'bag'}")
    on_error = lambda e: log.error(f"executor: {e}", throttle_duration_sec=5.0)   # noqa: E731
    t_service = 0.0
    while rclpy.ok():
        took = node.sweep()
        now = time.monotonic()
        if now - t_service >= SERVICE_S:
            t_service = now
            if not spin_once(ex, 0.0, rclpy.ok, on_error):
                break
        end = node.check_host(now)
        if end is not None:
            # Take the backlog and what is still in flight (the last step's messages, and
            # repairs of lost samples, which wait for the writers' next heartbeat): until
            # nothing has come for 2 s (at most 60 s).
            t_cap = time.monotonic() + 60.0
            t_idle = time.monotonic()
            while time.monotonic() < t_cap and time.monotonic() - t_idle < 2.0 and rclpy.ok():
                if node.sweep():
                    t_idle = time.monotonic()
                else:
                    spin_once(ex, POLL_S, rclpy.ok)
            run.rc = end[0]
            (log.error if run.rc else log.info)(end[1])
            break
        if not took:
            time.sleep(POLL_S)
    return run.rc


def _finish(run) -> None:
    """Close the bag and write ``recorder.json``, whatever ended the loop."""
    run.node.close(run.rc)
    g = run.node.gaps.report()
    print(f"recorder: {g['messages']} messages, {g['total_gaps']} gaps", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    """Entry point: 0 finished or stopped, 4 run aborted, 5 simulator host lost, 2 refused, 1 crash."""
    argv = sys.argv if argv is None else argv
    ap = argparse.ArgumentParser(prog="soft_arm.recorder", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=None, help="number of segments (parameter n_segments)")
    ap.add_argument("--out", default=None, help="directory: DIR/bag, DIR/recorder.json (parameter out_dir)")
    ap.add_argument("--record", choices=("aggregate", "all"), default=None,
                    help="aggregate (default): /arm/joint_states and the run's few topics; all: also every "
                         "segment's sensor, state and command (parameter record)")
    ap.add_argument("--rate", type=float, default=None,
                    help="control rate, Hz, for the step gaps (default: from the stamps; parameter control_rate_hz)")
    ap.add_argument("--from-start", action="store_true", help="count samples before the first received as gaps")
    ap.add_argument("--compression", choices=("zstd", "lz4", "none"), default=None)
    ap.add_argument("--no-stop", action="store_true", help="keep recording after the run has ended")
    a = ap.parse_args(remove_ros_args(argv)[1:])
    extra = []
    for flag, name, v in (("--n", "n_segments", a.n), ("--out", "out_dir", a.out), ("", "compression", a.compression),
                          ("", "record", a.record), ("", "control_rate_hz", a.rate)):
        if v is not None:
            extra += ["-p", f"{name}:={v}"]
    if a.from_start:
        extra += ["-p", "count_from_start:=true"]
    if a.no_stop:
        extra += ["-p", "stop_at_run_end:=false"]
    # A second --ros-args block is allowed: the flags become parameters there.
    # The SingleThreadedExecutor: rclpy's EventsExecutor gives no message info.
    return run_node(Recorder, _spin, args=list(argv) + (["--ros-args", *extra] if extra else []),
                    executor="single", finish=_finish, stop_signals=(signal.SIGTERM,))


if __name__ == "__main__":
    sys.exit(main())
