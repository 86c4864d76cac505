#!/usr/bin/env python3
"""Write the Foxglove layout of the arm (3D beam, tip plot, commands plot, status table).

    .venv/bin/python scripts/foxglove_layout.py [--n 40] [--out docs/foxglove_layout.json]

The layout is in the format the Foxglove app exports and imports ("Import from file"): panel
configs by id and the split tree. Its 3D panel shows ``/arm/beam_marker`` (so it works on a
recorded bag too) and ``/arm/scene`` (live only); the plots use the header stamps, which are
sim time both live and in the bag. ``tests/test_live_foxglove.py`` checks every topic and
message path it names against a recorded bag's schemas and the bridge's live channels.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from arm.foxglove_layout import layout  # noqa: E402
from common.atomic import atomic_file  # noqa: E402

__all__ = ["DEFAULT_OUT", "layout_text", "main"]

DEFAULT_OUT = ROOT / "docs" / "foxglove_layout.json"


def layout_text(n: int) -> str:
    """The layout file's text for ``n`` segments."""
    return json.dumps(layout(n), indent=2) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=40, help="number of segments (default 40)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="layout file to write (default docs/foxglove_layout.json)")
    args = ap.parse_args(argv)
    if args.n < 3:
        print(f"error: --n={args.n}: must be >= 3", file=sys.stderr)
        return 2
    text = layout_text(args.n).encode()
    atomic_file(Path(args.out), lambda f: f.write(text))
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
