"""The bag command: ``python -m rosio.bag reindex DIR``.

The command-line face of :mod:`rosio`'s bags (in the way rosbags keeps its CLI apart from
``rosbags.rosbag2``): the writer is :mod:`rosio.writer`, the recovery :mod:`rosio.reindex`.
``reindex`` makes a bag whose writer was killed readable again; it exits 0 when done and 2, with
one line on stderr, when ``DIR`` is not a bag.
"""

from __future__ import annotations

import argparse
import sys

from rosio.reindex import reindex

__all__ = ["main"]


def main(argv=None) -> int:
    """``python -m rosio.bag reindex DIR``: 0 done, 2 not a bag (one line on stderr)."""
    parser = argparse.ArgumentParser(
        prog="python -m rosio.bag",
        description="Tools for the rosbag2/MCAP bags rosio writes.")
    verbs = parser.add_subparsers(dest="verb", required=True)
    r = verbs.add_parser("reindex", help="make a bag whose writer was killed readable again: rewrite "
                                         "its MCAP file from the complete chunks and write metadata.yaml")
    r.add_argument("bag", help="the bag directory")
    args = parser.parse_args(argv)
    try:
        res = reindex(args.bag)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    what = ("the data section was complete" if res.complete
            else f"dropped {res.dropped_bytes} bytes of an incomplete chunk")
    print(f"{res.path}: {res.messages} messages in {res.chunks} chunks; {what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
