#!/usr/bin/env python3
"""Run a deployment plan across test hosts made of network namespaces on this machine.

    sudo .venv/bin/python scripts/netns_hosts.py PLAN --out DIR [--order a,b,sim] [-- SPAWN ARGS]

Makes one namespace per plan host (its plan address on ``eth0``, a bridge between them, no
default route, nothing linked to this machine's interfaces; ``spawner.netns``), starts
``scripts/spawn.py --plan PLAN --host NAME --out DIR/NAME`` inside each (in ``--order``, a
second apart), waits for all of them, prints one JSON line (each host's exit status and the bytes
its link carried) and removes every namespace it made, also on failure or Ctrl-C.
Exit status: 0 if every host exited 0, 1 otherwise, 2 bad input.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common.cli import ArgumentParser, run_main  # noqa: E402
from spawner.netns import NetnsHosts, available  # noqa: E402
from spawner.plan import read_plan  # noqa: E402


def run_plan(plan_path, out, *, order=None, spawn_args=(), prefix=None, timeout=600.0, on_running=None,
             stagger_s=1.0, extra_hosts=(), on_created=None, on_finished=None) -> dict:
    """Run a plan across namespaces; returns ``{"status": {host: rc}, "bytes": {host: {...}}, ...}``.

    ``on_running(hosts, procs)`` (optional) is called once every spawner is started, inside the
    namespaces' lifetime (the fault tests take links down from there). ``extra_hosts``: more
    ``(name, address)`` namespaces on the same switch that run no spawner (strangers of the
    security tests); ``on_created(hosts)`` is called once the namespaces exist, before any spawner
    starts, and ``on_finished(hosts)`` once every spawner has ended, before the leftovers are
    counted (a capture on the links, from before the start until after the run).
    """
    plan = read_plan(plan_path)
    names = [h.name for h in plan.hosts]
    order = list(order or names)
    out = Path(out)
    procs = {}
    with NetnsHosts([(h.name, h.address) for h in plan.hosts] + list(extra_hosts), prefix=prefix) as hosts:
        if on_created is not None:
            on_created(hosts)
        def on_term(*_):
            raise KeyboardInterrupt()
        old = signal.signal(signal.SIGTERM, on_term)   # SIGINT raises KeyboardInterrupt already
        try:
            for i, name in enumerate(order):
                if i:
                    time.sleep(stagger_s)
                argv = hosts.exec_argv(name, [sys.executable, str(ROOT / "scripts" / "spawn.py"), "--plan",
                                              str(Path(plan_path).resolve()), "--host", name, "--out",
                                              str((out / name).resolve()), *spawn_args])
                (out).mkdir(parents=True, exist_ok=True)
                log = open(out / f"{name}.console.log", "wb")
                procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                               start_new_session=True, cwd=ROOT)
                log.close()
            if on_running is not None:
                on_running(hosts, procs)
            t_end = time.monotonic() + timeout
            while any(p.poll() is None for p in procs.values()) and time.monotonic() < t_end:
                time.sleep(0.2)
            bytes_ = {name: hosts.link_bytes(name) for name in names}
            default_routes = {name: hosts.has_default_route(name) for name in names}
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in procs.values():
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    import os
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
            signal.signal(signal.SIGTERM, old)
        if on_finished is not None:
            on_finished(hosts)
        time.sleep(0.5)
        left = {name: len(hosts.pids(name)) for name in names}
        prefix = hosts.prefix
    return {"status": {n: procs[n].returncode for n in names}, "bytes": bytes_, "default_route": default_routes,
            "left_running": left,
            "prefix": prefix, "out": str(out)}


def _main(argv) -> int:
    ap = ArgumentParser(prog="netns_hosts.py", description=__doc__.splitlines()[0])
    ap.add_argument("plan")
    ap.add_argument("--out", required=True, help="directory; each host writes DIR/HOST")
    ap.add_argument("--order", default=None, help="start order of the hosts, comma-separated (default: plan order)")
    ap.add_argument("--prefix", default=None, help="namespace prefix (default sa-<random>)")
    ap.add_argument("--timeout", type=float, default=600.0, help="wall time for the whole run, s")
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    args = ap.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    why = available()
    if why:
        print(f"error: cannot make test hosts here: {why}", file=sys.stderr)
        return 2
    r = run_plan(args.plan, args.out, order=args.order.split(",") if args.order else None, spawn_args=extra,
                 prefix=args.prefix, timeout=args.timeout)
    print(json.dumps(r), flush=True)
    return 0 if all(v == 0 for v in r["status"].values()) else 1


def main(argv=None) -> int:
    return run_main(_main, argv, interrupted="interrupted: namespaces removed")


if __name__ == "__main__":
    sys.exit(main())
