"""CPU time per message of the bag writer (rosio.bag), optionally against another version of it.

Writes 50 000 JointState messages (CDR bytes as a raw subscription delivers them, 60 bytes,
spread over 40 topics as the simulator's N = 40 bag) into a zstd bag with 1 MB chunks and closes
it; reports process CPU time per message (wall time on a shared machine measures the load), the
best and the median of ``--reps`` repetitions, versions interleaved. Usage::

    python scripts/bench_bag_writer.py [--compare-with OLD_BAG_PY] [--reps 6]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _js_cdr(k: int) -> bytes:
    """sensor_msgs/JointState as CDR: name ["segment_01"], position [k] (see tests/test_ros2cli_bag.py)."""
    return (b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 1) + b"\x00\x00\x00\x00"
            + struct.pack("<II", 1, 11) + b"segment_01\x00\x00" + struct.pack("<I", 1)
            + struct.pack("<d", float(k)) + struct.pack("<II", 0, 0))


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod   # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def one(mod, msgs) -> float:
    """CPU seconds per message for one bag."""
    with tempfile.TemporaryDirectory() as d:
        w = mod.BagWriter(Path(d) / "b")
        for i in range(40):
            w.add_topic(f"/t{i}", "sensor_msgs/msg/JointState")
        t0 = time.process_time()
        for j in range(100):
            for i, b in enumerate(msgs):
                w.write(f"/t{i % 40}", b, j * 500 + i)
        w.close()
        return (time.process_time() - t0) / (100 * len(msgs))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--compare-with", type=Path, default=None, help="another bag.py to time the same way")
    p.add_argument("--reps", type=int, default=6)
    args = p.parse_args(argv)
    from rosio import bag
    versions = {"this": bag}
    if args.compare_with:
        versions["other"] = _load(args.compare_with, "other_bag")
    msgs = [_js_cdr(k) for k in range(500)]
    res = {k: [] for k in versions}
    for _ in range(args.reps):
        for k, mod in versions.items():
            res[k].append(one(mod, msgs) * 1e6)
    for k, v in res.items():
        print(f"{k}: {min(v):.2f} us/msg best, {statistics.median(v):.2f} median of {len(v)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
