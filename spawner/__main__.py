"""``python -m spawner``: the spawner's tools beside ``scripts/spawn.py`` (which runs the graph).

    python -m spawner certs --plan PLAN --out DIR [--days 365]

``certs`` makes the certificates of a ``security: tls`` plan (``spawner.tls.make_certs``): a CA
(``DIR/ca/ca.pem``, ``DIR/ca/ca.key``: the CA key never goes to a host) and for every plan host
``DIR/<host>/{ca.pem,cert.pem,key.pem}`` (P-256, keys mode 0600). It prints the CA's
``ca_sha256`` for the plan. It never overwrites: ``DIR`` must be new or empty.
Exit status 0, or 2 with one line on bad input.
"""

from __future__ import annotations

import sys

import spawner  # noqa: F401  (puts the soft_arm sources on sys.path)
from common.cli_errors import ArgumentParser, run_main
from spawner.plan import read_plan
from spawner.tls import make_certs

__all__ = ["main", "build_parser"]


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="python -m spawner", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="verb", required=True)
    c = sub.add_parser("certs", help="make the CA and the host certificates of a security: tls plan")
    c.add_argument("--plan", required=True, help="deployment plan (YAML): one certificate per host")
    c.add_argument("--out", required=True, help="certificate directory to make (new or empty; never overwritten)")
    c.add_argument("--days", type=float, default=365.0, help="host certificates' validity, days (default 365; "
                   "the CA: ten times that)")
    return p


def _certs(args) -> int:
    plan = read_plan(args.plan)
    digest = make_certs(plan, args.out, days=args.days)
    print(f"certificates of {len(plan.hosts)} host(s) in {args.out} "
          f"({', '.join(h.name for h in plan.hosts)}; CA key: {args.out}/ca/ca.key, keep it off the hosts)")
    print(f"ca_sha256: {digest}")
    return 0


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    return {"certs": _certs}[args.verb](args)


def main(argv=None) -> int:
    return run_main(_main, sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
