#!/usr/bin/env python3
"""Benchmark of the ``ros2`` CLI (ros2lite): ``topic hz`` accuracy and command latency.

    .venv/bin/python scripts/bench/ros2cli.py [--rate 100] [--seconds 20] [--window 200]
        [--repeats 5] [--domain-id 48] [--out scripts/bench/results/ros2cli.json]

A publisher process sends std_msgs/String at ``--rate`` Hz and records when it sent each
message (its true rate). ``ros2 topic hz`` runs against it for
``--seconds`` with ``--window`` messages; each report is compared with the publisher's own
send rate over the span that report covers (median and range of the ratio). Then each of
``node list``, ``topic list -t``, ``topic echo --once`` and ``param get`` is timed ``--repeats``
times (wall time of the whole process, discovery wait included). Prints medians and ratios as
one JSON object. DDS stays on loopback through the project's Fast DDS profile
(``soft_arm.dds``, as the spawner writes it).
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
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PKG_SRC = ROOT / "ros2_ws" / "src" / "soft_arm"
sys.path.insert(0, str(PKG_SRC))
from common.pythonpath import child_pythonpath  # noqa: E402
from soft_arm.dds import client_env, write_profile  # noqa: E402

_PUBLISHER = textwrap.dedent("""
    import sys, time, rclpy
    from std_msgs.msg import String
    rate = float(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    node.declare_parameter("gain", 1.25)
    pub = node.create_publisher(String, "/bench/chatter", 10)
    sent = []
    def tick():
        pub.publish(String(data="x"))
        sent.append(time.monotonic())
    node.create_timer(1.0 / rate, tick)
    print("ready", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    print(" ".join(repr(t) for t in sent), flush=True)
""")


def _cli(env, *argv, sigint_after=None, timeout=120):
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "ros2lite", *argv], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if sigint_after is not None:
        time.sleep(sigint_after)
        p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=timeout)
    return time.monotonic() - t0, p.returncode, out, err


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--window", type=int, default=200, help="hz window (messages)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--domain-id", type=int, default=48)
    ap.add_argument("--out", default=None, help="also write the JSON here (temp file + rename; an existing "
                    "file is replaced only if it is an earlier result of this benchmark)")
    args = ap.parse_args(argv)
    if args.out:
        from common.errors import OutputExistsError
        from common.outputs import check_file_target

        def is_own(path):
            doc = json.loads(Path(path).read_text())
            return isinstance(doc, dict) and str(doc.get("command", "")).startswith("scripts/bench/ros2cli.py")
        try:
            check_file_target(args.out, is_own, "scripts/bench/ros2cli.py")
        except OutputExistsError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    tmp = tempfile.TemporaryDirectory(prefix="bench-ros2cli-")
    profile = write_profile(Path(tmp.name) / "fastdds.xml", args.domain_id, 8)
    # ROS2LITE_NO_DAEMON: this benchmark times a command's own discovery (the daemon: bench/live.py)
    env = {**os.environ, **client_env(profile, args.domain_id), "ROS2LITE_NO_DELEGATE": "1",
           "ROS2LITE_NO_DAEMON": "1", "PYTHONPATH": child_pythonpath()}
    pub = subprocess.Popen([sys.executable, "-c", _PUBLISHER, str(args.rate)], env=env,
                           stdout=subprocess.PIPE, text=True)
    assert pub.stdout.readline().strip() == "ready"
    result = {"command": "scripts/bench/ros2cli.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "publisher_rate_hz": args.rate}
    try:
        # hz: stamp each report line on arrival (CLOCK_MONOTONIC is shared by all processes)
        hz = subprocess.Popen([sys.executable, "-m", "ros2lite", "topic", "hz", "/bench/chatter",
                               "--window", str(args.window)], cwd=ROOT, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        reports = []
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            line = hz.stdout.readline()
            if not line:
                break
            m = re.match(r"average rate: (\d+\.\d+)", line)
            if m:
                stats = hz.stdout.readline()
                n = int(stats.rsplit("window: ", 1)[1])
                reports.append((time.monotonic(), float(m.group(1)), n))
        hz.send_signal(signal.SIGINT)
        hz.communicate(timeout=30)
        result["hz_reports"] = len(reports)
        latency = {}
        for name, cmd in {"node list": ("node", "list"), "topic list -t": ("topic", "list", "-t"),
                          "topic echo --once": ("topic", "echo", "/bench/chatter", "--once"),
                          "param get": ("param", "get", "/bench_publisher", "gain")}.items():
            times = []
            for _ in range(args.repeats):
                wall, rc, out, err = _cli(env, *cmd)
                if rc != 0:
                    raise SystemExit(f"{name} failed: {err.strip()}")
                times.append(wall)
            latency[name] = {"median_s": round(statistics.median(times), 3),
                             "min_s": round(min(times), 3), "max_s": round(max(times), 3)}
        result["latency"] = latency
    finally:
        pub.send_signal(signal.SIGINT)
        tail, _ = pub.communicate(timeout=30)
    sent = [float(x) for x in tail.split()]
    # compare each report with the publisher's own send rate over the span the report covers
    # (its last `window` intervals, i.e. window / rate seconds before the report arrived)
    ratios = []
    for t_report, rate, n in reports[1:]:
        span = n / rate
        inside = [t for t in sent if t_report - span <= t <= t_report]
        if len(inside) > 2:
            true = (len(inside) - 1) / (inside[-1] - inside[0])
            ratios.append(rate / true)
    result["hz_rates"] = [r for _, r, _ in reports]
    result["hz_over_true_median"] = round(statistics.median(ratios), 4) if ratios else None
    result["hz_over_true_range"] = [round(min(ratios), 4), round(max(ratios), 4)] if ratios else None
    result["load_average"] = [round(x, 2) for x in os.getloadavg()]
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        from common.atomic import atomic_file
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_file(out, lambda f: f.write((text + "\n").encode()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
