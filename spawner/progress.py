"""The live line of a run on a terminal (``scripts/spawn.py`` without ``--quiet``)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

__all__ = ["Progress"]


class Progress:
    """The live line on a terminal: step k of K, steps/s, late periods, overruns, fallback steps, ETA
    (from the simulator's ``progress.json``, rewritten once a second)."""

    def __init__(self):
        self.shown = False
        self._last = None        # (wall, step) of the previous reading
        self._at = 0.0

    def show(self, path) -> None:
        now = time.monotonic()
        if now - self._at < 1.0:
            return
        self._at = now
        try:
            p = json.loads(Path(path).read_text())
            k, total, wall = int(p["step"]), p.get("total_steps"), float(p["wall"])
        except (OSError, ValueError, KeyError, TypeError):
            return
        rate = None
        if self._last is not None and wall > self._last[0]:
            rate = (k - self._last[1]) / (wall - self._last[0])
        self._last = (wall, k)
        of = f" of {total}" if total else ""
        eta = f", ETA {(total - k) / rate:.0f} s" if total and rate else ""
        line = (f"step {k}{of}" + (f", {rate:.1f} steps/s" if rate is not None else "")
                + f", late {p.get('late_periods', 0)}, overruns {p.get('overruns', 0)}, "
                  f"fallback steps {p.get('fallback_steps', 0)}{eta}")
        sys.stdout.write("\r\033[K" + line)
        sys.stdout.flush()
        self.shown = True

    def clear(self) -> None:
        if self.shown:
            sys.stdout.write("\r\033[K")
            sys.stdout.flush()
            self.shown = False
