#!/usr/bin/env python3
"""Cost of one look at the graph for the rogue watch: N command topics listed, counted, or both.

    python scripts/bench/graph_look.py --n 40 --repeat 200

One node with N publishers (its own graph cache: the listings are local calls, as in the
simulator); prints the wall-time median and 99th percentile of each way of looking and its mean CPU time
(the figure that does not depend on the machine's load), in ms.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT / "ros2_ws" / "src" / "soft_arm"), str(ROOT)]


def _stats(ts):
    ts = sorted(ts)
    return ts[len(ts) // 2] * 1e3, ts[min(len(ts) - 1, int(0.99 * len(ts)))] * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="number of command topics (default 40)")
    ap.add_argument("--repeat", type=int, default=200, help="looks per way (default 200)")
    args = ap.parse_args(argv)
    if not (1 <= args.n <= 10000 and 1 <= args.repeat <= 100000):
        print(f"error: --n {args.n} / --repeat {args.repeat}: must be in [1, 10000] / [1, 100000]", file=sys.stderr)
        return 2
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from arm.names import NAMESPACE, command_topic
    from soft_arm.rogue_graph import GraphLook, listings
    rclpy.init()
    try:
        node = Node("bench_graph_look", namespace=NAMESPACE)
        topics = [f"{NAMESPACE}/{command_topic(i, args.n)}" for i in range(1, args.n + 1)]
        pubs = [node.create_publisher(JointState, t, 10) for t in topics]
        look = GraphLook(node)
        ways = {"listing every topic": lambda: listings(node, topics),
                "counting every topic": lambda: [node.count_publishers(t) for t in topics],
                "GraphLook (count, list the changed and 4 in turn)": lambda: look(topics)}
        for name, f in ways.items():
            for _ in range(10):
                f()
            ts = []
            c0 = time.process_time()
            for _ in range(args.repeat):
                t = time.perf_counter()
                f()
                ts.append(time.perf_counter() - t)
            cpu = (time.process_time() - c0) / args.repeat * 1e3
            med, p99 = _stats(ts)
            print(f"N={args.n} {name}: wall median {med:.3f} ms, p99 {p99:.3f} ms; CPU {cpu:.3f} ms per look")
        del pubs
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
