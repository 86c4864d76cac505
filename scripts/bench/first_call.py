#!/usr/bin/env python3
"""The first ``ros2 node list`` from a second shell against a running arm.

    .venv/bin/python scripts/bench/first_call.py [--n 40] [--gains DIR] [--delay 6] [--repeats 3] [--domain-id 49]
        [--duration 0]

Starts the arm (until stopped, or with ``--duration D`` for D s of sim time with ``--daemon``, as
``make demo`` on a terminal runs), reads its export lines, waits ``--delay`` s after "graph complete"
(the time a person takes to paste the exports), then times, alternating, a fresh ``ros2 node
list`` through the daemon the spawner started and one with ``--no-daemon`` (its own discovery
wait); every call is a new process, wall time from start to exit. Prints one JSON object
(medians, the node counts, the load average before).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--gains", default=None, help="gain directory (default: the shipped set for N)")
    ap.add_argument("--delay", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--domain-id", type=int, default=49)
    ap.add_argument("--duration", type=float, default=0.0,
                    help="sim time of the run, s (default 0: until stopped); a finite run gets --daemon")
    a = ap.parse_args(argv)
    load = open("/proc/loadavg").read().split()[:3]
    tmp = Path(tempfile.mkdtemp(prefix="softarm-first-call-"))
    spawn = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "spawn.py"), "--n", str(a.n), "--duration",
                              f"{a.duration:g}", "--domain-id", str(a.domain_id), "--out", str(tmp / "run"), "--no-bag",
                              *(["--daemon"] if a.duration else []), *(["--gains", a.gains] if a.gains else [])],
                             cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    env = {k: v for k, v in os.environ.items() if k != "ROS2LITE_NO_DAEMON"}
    env["ROS2LITE_NO_DELEGATE"] = "1"
    ros2 = [sys.executable, "-m", "ros2lite"]
    times = {"daemon": [], "no_daemon": []}
    counts = {}
    ended_before = None
    try:
        for line in spawn.stdout:
            m = re.match(r"export (\w+)=(.*)", line.strip())
            if m:
                env[m.group(1)] = m.group(2).strip("'")
            if line.startswith("graph complete after"):
                break
        else:
            raise SystemExit(f"error: the arm did not start (spawn.py exit status {spawn.wait()})")
        time.sleep(a.delay)
        for i in range(a.repeats):
            if spawn.poll() is not None:
                ended_before = i          # a finite run that ended before the calls did (raise --duration)
                break
            for kind, extra in (("daemon", []), ("no_daemon", ["--no-daemon"])):
                t0 = time.monotonic()
                r = subprocess.run(ros2 + ["node", "list", *extra], env=env, cwd=ROOT, capture_output=True, text=True,
                                   timeout=120)
                times[kind].append(time.monotonic() - t0)
                counts.setdefault(kind, []).append(len(r.stdout.splitlines()))
    finally:
        os.killpg(spawn.pid, signal.SIGINT)
        spawn.wait(timeout=60)
    print(json.dumps({"n": a.n, "duration": a.duration, "delay_s": a.delay, "load_before": load,
                      "load_after": open("/proc/loadavg").read().split()[:3], "run_ended_before_repeat": ended_before,
                      "first_call_daemon_s": times["daemon"][0],
                      "median_daemon_s": statistics.median(times["daemon"]),
                      "median_no_daemon_s": statistics.median(times["no_daemon"]),
                      "all_s": times, "nodes_listed": counts}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
