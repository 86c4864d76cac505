"""Whether a process still runs: the one check the daemon, the benchmarks and the tests share."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["process_alive"]


def process_alive(pid: int) -> bool:
    """Whether ``pid`` is a live process of this machine.

    A zombie (exited, not yet reaped by its parent, e.g. a detached daemon's) counts as gone; a
    process this one may not signal counts as alive.
    """
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False
