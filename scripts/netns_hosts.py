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
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common.cli_errors import ArgumentParser, run_main  # noqa: E402
from spawner.netns import available, run_plan  # noqa: E402,F401  (run_plan: also imported from here)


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
