#!/usr/bin/env python3
"""The step topics' CDR: ``arm.wire`` against rclpy's serializer, per message (no DDS).

    .venv/bin/python scripts/bench/wire.py [--reps 7] [--number 5000] [--tree CHECKOUT]

One step message of each kind (a sensor / state: one name, position and velocity; a command:
effort and a row frame_id): rclpy's ``deserialize_message`` (bytes -> JointState, what a typed
subscription costs) and ``serialize_message`` plus the two field sets a node made per message,
against ``arm.wire.decode_joint_state`` / ``encode_joint_state``; and what the nodes exchange:
``arm.wire``'s own bytes of a sensor (a layout read before) taken, and the simulator's
``/arm/joint_states`` at N = 40 published (message fields set and serialized, against the bytes).
Prints the median over ``--reps`` repeats of microseconds per call (CPU time) and the ratios,
with the load average. ``--tree`` takes ``arm.wire`` from another checkout (side by side).
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

_TREE = sys.argv[sys.argv.index("--tree") + 1] if "--tree" in sys.argv else str(Path(__file__).resolve().parents[2])
sys.path.insert(0, _TREE)

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from arm.wire import decode_joint_state, encode_joint_state  # noqa: E402


def per_call(fn, number: int) -> float:
    t0 = time.process_time()
    for _ in range(number):
        fn()
    return (time.process_time() - t0) / number * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--number", type=int, default=5000)
    ap.add_argument("--tree", default=_TREE, help="the checkout whose arm.wire is measured")
    a = ap.parse_args()
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 340_000_000
    m.name = ["segment_07"]
    m.position, m.velocity = [0.125], [-0.5]
    data = serialize_message(m)

    def rclpy_out():
        m.position = [0.125]
        m.velocity = [-0.5]
        serialize_message(m)
    from array import array
    own = encode_joint_state(12, 340_000_000, "", ("segment_07",), (0.125,), (-0.5,), ())
    decode_joint_state(own)
    n = 40
    labels = tuple(f"segment_{i:02d}" for i in range(1, n + 1))
    x = [0.001 * i for i in range(2 * n)]
    u = [float("nan")] * 3 + [0.5] * (n - 3)
    js = JointState()
    js.header.frame_id = "arm_base"
    js.name = list(labels)

    def rclpy_joints():
        js.header.stamp.sec, js.header.stamp.nanosec = 12, 340_000_000
        js.position = array("d", x[:n])
        js.velocity = array("d", x[n:])
        js.effort = array("d", u)
        serialize_message(js)
    cases = {
        "take a node's bytes (bytes -> fields)": (lambda: deserialize_message(own, JointState),
                                                  lambda: decode_joint_state(own)),
        "publish /arm/joint_states, N = 40": (rclpy_joints, lambda: encode_joint_state(
            12, 340_000_000, "arm_base", labels, x[:n], x[n:], u)),
        "take (bytes -> fields)": (lambda: deserialize_message(data, JointState), lambda: decode_joint_state(data)),
        "publish (fields -> bytes)": (rclpy_out, lambda: encode_joint_state(12, 340_000_000, "", ("segment_07",),
                                                                            (0.125,), (-0.5,), ())),
    }
    res = {"tree": a.tree, "loadavg": os.getloadavg()}
    for name, (ref, mine) in cases.items():
        r, w = [], []
        for _ in range(a.reps):
            r.append(per_call(ref, a.number))
            w.append(per_call(mine, a.number))
        res[name] = {"rclpy_us": statistics.median(r), "arm_wire_us": statistics.median(w),
                     "ratio": statistics.median(r) / statistics.median(w)}
    res["loadavg_after"] = os.getloadavg()
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
