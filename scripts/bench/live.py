#!/usr/bin/env python3
"""Benchmarks of the live view: the Foxglove bridge's cost and the ``ros2`` daemon's speed.

    .venv/bin/python scripts/bench/live.py bridge [--n 40] [--duration 10] [--repeats 2] [--domain-id 66]
    .venv/bin/python scripts/bench/live.py daemon [--n 10] [--repeats 7] [--domain-id 67]

``bridge``: the N-segment arm in lockstep (bag on), ``--duration`` s of sim time per run, in
rounds of three configurations run back to back (so that a change of the machine's load hits
all three alike): no bridge; the bridge with a client watching ``/arm/scene``, ``/arm/status``
and the tip's state; the bridge with a client subscribed to every channel. The client is a
plain WebSocket client (``websockets``) in its own process. Reports each run's steps/s
(``summary.json``), the medians and the slowdowns against no bridge, and the bridge's share of
the CPU time of all graph processes (a figure other jobs on the machine do not move).

``daemon``: against a running N-segment arm, ``ros2 node list`` (process start to exit) with
the daemon (the first call, which starts it, reported apart) and with ``--no-daemon``; each
listing is checked for completeness (every node of the arm, once).
Prints one JSON object; ``--out`` also writes it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from common.pythonpath import child_pythonpath  # noqa: E402
from spawner.harness import node_env, spawned_arm  # noqa: E402

_CLIENT = textwrap.dedent("""
    import asyncio, json, sys, websockets
    url, want = sys.argv[1], sys.argv[2]
    async def main():
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
            chans = {}
            # the server may advertise in several messages: read until a quiet second
            while True:
                try:
                    m = json.loads(await asyncio.wait_for(ws.recv(), 1.0))
                except asyncio.TimeoutError:
                    if chans:
                        break
                    continue
                if m.get("op") == "advertise":
                    chans.update({c["topic"]: c["id"] for c in m["channels"]})
            topics = sorted(chans) if want == "all" else want.split(",")
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": chans[t]} for i, t in enumerate(topics)]}))
            print("subscribed", len(topics), flush=True)
            try:
                while True:
                    await ws.recv()
            except websockets.ConnectionClosed:
                pass   # the run ended and the bridge with it
    asyncio.run(main())
""")


def _cpu_s(pid):
    """CPU time (user + system) of a live process, s; None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _CpuSampler:
    """The last CPU time seen of each graph process (sampled every 0.25 s until they exit).

    The machine is shared, so steps/s move with other jobs' load; CPU seconds spent by the
    bridge per step do not, and say what the bridge costs the arm's cores.
    """

    def __init__(self, arm):
        import threading
        self.arm, self.last, self.stop = arm, {}, threading.Event()
        self.t = threading.Thread(target=self.run, daemon=True)
        self.t.start()

    def run(self):
        self.first = None
        while not self.stop.is_set():
            for name, pid in (self.arm.spawn_state().get("pids") or {}).items():
                v = _cpu_s(pid) if pid else None
                if v is not None:
                    self.last[name] = v
            if self.first is None and self.arm.running():
                self.first = dict(self.last)   # start-up (imports, discovery) is not the stepping cost
            time.sleep(0.25)

    def result(self):
        self.stop.set()
        self.t.join()
        first = self.first or {}
        d = {k: v - first.get(k, 0.0) for k, v in self.last.items()}
        return {"bridge_cpu_s": d.get("foxglove_bridge"),
                "graph_cpu_s": sum(v for k, v in d.items() if k != "foxglove_bridge")}


def _run_arm(n, duration, domain, bridge, watch):
    """One lockstep run; returns steps/s and the client's subscription count."""
    extra = ["--no-plot"] + (["--foxglove", "127.0.0.1:0"] if bridge else [])
    client = None
    subscribed = None
    with tempfile.TemporaryDirectory(prefix="softarm-bench-live-") as tmp:
        out = Path(tmp) / "run"
        with spawned_arm(n=n, domain_id=domain, mode="lockstep", duration=duration, extra_args=extra,
                         out_dir=out, wait_running=False, start_timeout=300) as arm:
            if bridge:
                t0 = time.monotonic()
                while not (out / "foxglove.json").exists():
                    if time.monotonic() - t0 > 120:
                        raise RuntimeError("the bridge never listened")
                    time.sleep(0.1)
                url = json.loads((out / "foxglove.json").read_text())["url"]
                if watch:
                    client = subprocess.Popen([sys.executable, "-c", _CLIENT, url, watch], stdout=subprocess.PIPE,
                                              text=True, start_new_session=True)
                    subscribed = int(client.stdout.readline().split()[1])
            sampler = _CpuSampler(arm)
            rc = arm.wait(duration * 200 + 300)
            cpu = sampler.result()
            if client is not None:
                client.send_signal(signal.SIGINT)
                client.kill()
                client.wait()
            s = arm.summary()
        if rc != 0:
            raise RuntimeError(f"run failed ({rc}): {s.get('status')} {s.get('reason')}")
        return {"steps_per_s": s["steps_per_s"], "rel_dev_offline": s["rel_dev_offline"], "subscribed": subscribed,
                "load_avg_1m": os.getloadavg()[0], "steps": s["steps"], **cpu}


def bench_bridge(args):
    tip = f"/arm/segment_{args.n:02d}/state"
    configs = {"no_bridge": (False, None), "scene_status_tip": (True, f"/arm/scene,/arm/status,{tip}"),
               "every_channel": (True, "all")}
    if args.only:
        configs = {k: v for k, v in configs.items() if k in args.only}
    runs = {k: [] for k in configs}
    for r in range(args.repeats):
        for name, (bridge, watch) in configs.items():
            res = _run_arm(args.n, args.duration, args.domain_id, bridge, watch)
            runs[name].append(res)
            print(f"round {r + 1} {name}: {res}", file=sys.stderr, flush=True)
    med = {k: statistics.median(x["steps_per_s"] for x in v) for k, v in runs.items()}
    if set(runs) != set(configs) or "no_bridge" not in runs:
        return {"what": "bridge", "n": args.n, "runs": runs, "median_steps_per_s": med,
                "bridge_cpu_share": {k: statistics.median(x["bridge_cpu_s"] / (x["bridge_cpu_s"] + x["graph_cpu_s"])
                                                          for x in v) for k, v in runs.items() if k != "no_bridge"}}
    return {"what": "bridge", "n": args.n, "duration_s": args.duration, "repeats": args.repeats, "runs": runs,
            "median_steps_per_s": med,
            "slowdown_scene_status_tip": 1.0 - med["scene_status_tip"] / med["no_bridge"],
            "slowdown_every_channel": 1.0 - med["every_channel"] / med["no_bridge"],
            "max_rel_dev_offline": max(x["rel_dev_offline"] for v in runs.values() for x in v),
            "bridge_cpu_share": {k: statistics.median(x["bridge_cpu_s"] / (x["bridge_cpu_s"] + x["graph_cpu_s"])
                                                      for x in v) for k, v in runs.items() if k != "no_bridge"}}


def _listing(env, *extra):
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "ros2lite", "node", "list", *extra], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    return time.monotonic() - t0, r.stdout.split()


def bench_daemon(args):
    n = args.n
    want = ["/arm/beam_simulator"] + [f"/arm/segment_{i:02d}" for i in range(1, n + 1)]
    with tempfile.TemporaryDirectory(prefix="ros2lite-daemon-bench-") as ddir, \
            spawned_arm(n=n, domain_id=args.domain_id, mode="lockstep", duration=0, extra_args=("--no-plot",)) as arm:
        env = {**node_env(), **arm.env, "ROS2LITE_NO_DELEGATE": "1", "ROS2LITE_DAEMON_DIR": ddir}
        env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
        try:
            first, names = _listing(env)
            complete = [names == want]
            warm = []
            for _ in range(args.repeats):
                t, names = _listing(env)
                warm.append(t)
                complete.append(names == want)
            direct = []
            for _ in range(max(3, args.repeats // 2)):
                t, names = _listing(env, "--no-daemon")
                direct.append(t)
                complete.append(names == want)
            bare = []
            for _ in range(args.repeats):
                t0 = time.monotonic()
                subprocess.run([sys.executable, "-c", "pass"], env=env, check=True)
                bare.append(time.monotonic() - t0)
        finally:
            subprocess.run([sys.executable, "-m", "ros2lite", "daemon", "stop"], cwd=ROOT, env=env,
                           capture_output=True, timeout=60)
    ref = (0.65, 0.8)
    med = statistics.median(warm)
    return {"what": "daemon", "n": n, "first_call_s": first, "with_daemon_s": warm, "with_daemon_median_s": med,
            "no_daemon_s": direct, "no_daemon_median_s": statistics.median(direct),
            "python_start_median_s": statistics.median(bare), "all_complete": all(complete),
            "ros2cli_daemon_reference_s": ref, "ratio_to_reference": [med / ref[1], med / ref[0]],
            "load_avg_1m": os.getloadavg()[0]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("bridge", "daemon"))
    ap.add_argument("--n", type=int, default=None, help="segments (default 40 for bridge, 10 for daemon)")
    ap.add_argument("--duration", type=float, default=10.0, help="sim s per bridge run (default 10)")
    ap.add_argument("--repeats", type=int, default=None,
                    help="rounds (bridge, default 2) or listings (daemon, default 7)")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--only", nargs="+", default=None, choices=("no_bridge", "scene_status_tip", "every_channel"),
                    help="bridge: run only these configurations")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.what == "bridge":
        args.n, args.repeats = args.n or 40, args.repeats or 2
        args.domain_id = 66 if args.domain_id is None else args.domain_id
        res = bench_bridge(args)
    else:
        args.n, args.repeats = args.n or 10, args.repeats or 7
        args.domain_id = 67 if args.domain_id is None else args.domain_id
        res = bench_daemon(args)
    text = json.dumps(res, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
