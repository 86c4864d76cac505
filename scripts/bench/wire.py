#!/usr/bin/env python3
"""The step topics' CDR: ``arm.wire`` against rclpy's serializer, per message (no DDS).

    .venv/bin/python scripts/bench/wire.py [--reps 7] [--number 5000]

One step message of each kind (a sensor / state: one name, position and velocity; a command:
effort and a row frame_id): rclpy's ``deserialize_message`` (bytes -> JointState, what a typed
subscription costs) and ``serialize_message`` plus the two field sets a node made per message,
against ``arm.wire.decode_joint_state`` / ``encode_joint_state``. Prints the median over
``--reps`` repeats of microseconds per call (CPU time) and the ratios, with the load average.
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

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
    cases = {
        "take (bytes -> fields)": (lambda: deserialize_message(data, JointState), lambda: decode_joint_state(data)),
        "publish (fields -> bytes)": (rclpy_out, lambda: encode_joint_state(12, 340_000_000, "", ("segment_07",),
                                                                            (0.125,), (-0.5,), ())),
    }
    res = {"loadavg": os.getloadavg()}
    for name, (ref, mine) in cases.items():
        r, w = [], []
        for _ in range(a.reps):
            r.append(per_call(ref, a.number))
            w.append(per_call(mine, a.number))
        res[name] = {"rclpy_us": statistics.median(r), "arm_wire_us": statistics.median(w),
                     "ratio": statistics.median(r) / statistics.median(w)}
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
