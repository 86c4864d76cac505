"""Clock watch: says when the arm's sim time passes given instants, and kicks it at others.

Started by the spawner for fault injection (``spawn.py --kill SEG@T --kick-at T``): it follows
``/clock`` and prints ``at <T> <sim time>`` on stdout as soon as sim time reaches each ``--at``
instant (the spawner then kills the segment scheduled for it), and calls the simulator's kick
service (std_srvs/Trigger) at each ``--kick-at`` instant. Exit status 0 when every instant has
passed or on SIGINT, 2 on bad arguments, 1 on a crash.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger
from rclpy.utilities import remove_ros_args

from arm.names import KICK_SERVICE, NAMESPACE
from soft_arm.qos import CLOCK_QOS
from soft_arm.runtime import run_node, spin_once, stamp_ns


class ClockWatch(Node):
    """Follows /clock; reports the ``at`` instants and kicks at the ``kick_at`` instants (s of sim time)."""

    def __init__(self, at, kick_at):
        super().__init__("clock_watch", namespace=NAMESPACE)
        self.pending_at = sorted(float(t) for t in at)
        self.pending_kick = sorted(float(t) for t in kick_at)
        self.kick = self.create_client(Trigger, KICK_SERVICE)
        self.create_subscription(Clock, "/clock", self._on_clock, CLOCK_QOS)
        self._calls = []

    def _on_clock(self, msg: Clock) -> None:
        t = stamp_ns(msg.clock) * 1e-9
        while self.pending_at and t >= self.pending_at[0] - 1e-9:
            print(f"at {self.pending_at.pop(0)!r} {t!r}", flush=True)
        while self.pending_kick and t >= self.pending_kick[0] - 1e-9:
            self.pending_kick.pop(0)
            self._calls.append(self.kick.call_async(Trigger.Request()))
            print(f"kick {t!r}", flush=True)

    def done(self) -> bool:
        return not self.pending_at and not self.pending_kick and all(f.done() for f in self._calls)


def _spin(run) -> None:
    node, ex = run.node, run.ex
    while spin_once(ex, 0.05, rclpy.ok) and not node.done():
        pass
    t_end = time.monotonic() + 1.0    # let the last service response arrive
    while time.monotonic() < t_end and not node.done() and spin_once(ex, 0.05, rclpy.ok):
        pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="clock_watch", description=__doc__.splitlines()[0])
    ap.add_argument("--at", type=float, nargs="*", default=[], help="sim times to report, s")
    ap.add_argument("--kick-at", type=float, nargs="*", default=[], help="sim times to kick the arm, s")
    argv = sys.argv if argv is None else argv
    args = ap.parse_args(remove_ros_args(argv)[1:])
    if any(not t >= 0 for t in args.at + args.kick_at):
        ap.error("instants must be >= 0 s")
    return run_node(lambda: ClockWatch(args.at, args.kick_at), _spin, args=argv, executor="single")


if __name__ == "__main__":
    sys.exit(main())
