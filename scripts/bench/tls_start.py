#!/usr/bin/env python3
"""Benchmark: how often the three-host TLS arm comes up (plan ``security: tls``), start after start.

    sudo nohup flock /tmp/softarm-ros.lock .venv/bin/python scripts/bench/tls_start.py \
        --out scripts/bench/results/tls_start.json --starts 20 > scripts/bench/results/tls_start.log 2>&1 &

The plan of tests/test_graph_multihost_tls.py (hosts ``sim``: simulator + recorder, ``a``: segments
1-5, ``b``: segments 6-10 with ``tls_port`` 27300; ``--same-ports``: every host from 27100, the plan of
``scripts/bench/tls.py``) as network namespaces, lockstep for
``--duration`` s of simulated time, hosts started in the order a, b, sim a second apart. A start
counts as connected if the simulator stepped to the end (summary ``completed``: every segment
was ready, which needs every pair of processes connected); a clean exit, if every host also
exited 0. Each start also records, ``--snapshot-s`` after the spawners started, every TCP connection of
every host (``ss -tni`` in its namespace): which pairs of arm ports are connected, and how many
bytes wait unread. Each row is appended to ``--out`` as it comes, with ``/proc/loadavg``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import spawner  # noqa: E402,F401

ADDR = {"sim": "10.213.78.1", "a": "10.213.78.2", "b": "10.213.78.3"}


def _plan(tmp: Path, gains: Path, certs: Path, digest: str, duration: float, start_timeout: float,
          same_ports: bool = False) -> Path:
    import yaml
    b = {"address": ADDR["b"], "segments": "6-10"} if same_ports else {"address": ADDR["b"], "segments": "6-10",
                                                                        "tls_port": 27300}
    d = {"n": 10, "hosts": {"sim": {"address": ADDR["sim"], "simulator": True, "recorder": True},
                            "a": {"address": ADDR["a"], "segments": "1-5"}, "b": b},
         "domain_id": 78, "gains": str(gains), "duration": duration, "start_timeout": start_timeout,
         "security": "tls", "certs": str(certs), "ca_sha256": digest}
    f = tmp / "plan.yaml"
    f.write_text(yaml.safe_dump(d, sort_keys=False))
    return f


def _connections(hosts, plan) -> dict:
    """Every TCP socket of every host on an arm port (``ss -tniH`` in its namespace), per host.

    Each row: state, local and peer address, the queues (for a LISTEN socket, Recv-Q is the number
    of connections waiting to be accepted) and ``bytes_received`` / ``bytes_acked`` of the
    connection (a pair connected but idle carries a few hundred bytes of keep-alives only).
    """
    import re
    from spawner.tls import all_listeners
    ports = {p for _, p in all_listeners(plan)}
    out = {}
    for h in plan.hosts:
        r = subprocess.run(hosts.exec_argv(h.name, ["ss", "-tniaH"]), capture_output=True, text=True)
        rows, cur = [], None
        for line in r.stdout.splitlines():
            if not line.startswith((" ", "\t")):
                f = line.split()
                cur = None
                if len(f) < 5:
                    continue
                state, rq, sq, local, peer = f[:5]
                lp = int(local.rsplit(":", 1)[1])
                pp = int(peer.rsplit(":", 1)[1]) if peer.rsplit(":", 1)[1].isdigit() else 0
                if lp in ports or pp in ports:
                    cur = {"state": state, "local": local, "peer": peer, "recv_q": int(rq), "send_q": int(sq)}
                    rows.append(cur)
            elif cur is not None:
                for k in ("bytes_received", "bytes_acked"):
                    m = re.search(rf"\b{k}:(\d+)", line)
                    if m:
                        cur[k] = int(m.group(1))
        out[h.name] = rows
    return out


def run_start(tmp: Path, k: int, plan_file: Path, snapshot_s: float) -> dict:
    from spawner.netns import run_plan
    from spawner.plan import read_plan
    plan = read_plan(plan_file)
    out = tmp / f"run-{k}"
    load = Path("/proc/loadavg").read_text().split()[:3]
    snap = {}

    def during(hosts, procs):
        def take():
            time.sleep(snapshot_s)
            if not (out / "sim" / "summary.json").exists():
                snap.update(_connections(hosts, plan))
        threading.Thread(target=take, daemon=True).start()

    t0 = time.time()
    r = run_plan(plan_file, out, order=["a", "b", "sim"], spawn_args=["--no-plot", "--quiet", "--skip-check"],
                 timeout=600, on_running=during)
    wall = time.time() - t0
    try:
        s = json.loads((out / "sim" / "summary.json").read_text())
    except (OSError, ValueError):
        s = {}
    logs = {h: (out / f"{h}.console.log").read_text(errors="replace")[-1500:] for h in ADDR}
    # Connected: every segment was ready and the simulator stepped to the end (it needs every pair).
    ok = s.get("status") == "completed"
    clean = all(v == 0 for v in r["status"].values())
    return {"start": k, "connected": ok, "clean_exit": clean, "status": s.get("status"), "exit": r["status"],
            "first_step_s": s.get("time_to_first_step_s"), "wall_s": wall, "loadavg": load,
            "tcp_at_snapshot": snap, "console_tails": None if ok and clean else logs}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--duration", type=float, default=1.0, help="sim s of each lockstep run")
    ap.add_argument("--start-timeout", type=float, default=60.0, help="plan start_timeout, s")
    ap.add_argument("--snapshot-s", type=float, default=40.0,
                    help="wall s after the spawners start at which a start not yet running is looked at")
    ap.add_argument("--same-ports", action="store_true",
                    help="every host's ports from the default tls_port 27100 (scripts/bench/tls.py's plan): pairs of "
                         "equal ports on two hosts, opened by the lower address")
    ap.add_argument("--keep", default=None, help="keep the run directories under this directory")
    args = ap.parse_args(argv)
    from spawner.netns import sigterm_as_interrupt
    sigterm_as_interrupt()
    from spawner.harness import gains_for
    from spawner.plan import read_plan
    from spawner.tls import make_certs
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="softarm-bench-tls-start-") as tmp:
        tmp = Path(args.keep) if args.keep else Path(tmp)
        tmp.mkdir(parents=True, exist_ok=True)
        certs = tmp / "certs"
        gains = gains_for(10)
        digest = make_certs(read_plan(_plan(tmp, gains, certs, "0" * 64, 1.0, 60.0)), certs)
        plan_file = _plan(tmp, gains, certs, digest, args.duration, args.start_timeout, args.same_ports)
        for k in range(args.starts):
            row = run_start(tmp, k, plan_file, args.snapshot_s)
            rows.append(row)
            out.write_text(json.dumps({"rows": rows}, indent=1))
            keys = ("start", "connected", "clean_exit", "status", "exit", "first_step_s", "wall_s", "loadavg")
            print(json.dumps({x: row[x] for x in keys}), flush=True)
    n_ok = sum(r["connected"] for r in rows)
    firsts = [r["first_step_s"] for r in rows if r["connected"] and r["first_step_s"] is not None]
    summary = {"starts": len(rows), "connected": n_ok, "clean_exit": sum(r["clean_exit"] for r in rows),
               "first_step_s_median": statistics.median(firsts) if firsts else None}
    print(json.dumps(summary), flush=True)
    out.write_text(json.dumps({"rows": rows, "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
