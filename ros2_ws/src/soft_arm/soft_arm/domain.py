"""One arm per DDS domain: a per-domain lock on this machine and a short graph probe beyond it.

Two spawners on one ROS_DOMAIN_ID would feed each other's segments (duplicate and stale
drops) or hang in the start handshake. :class:`DomainLock` makes that impossible on one
machine: an ``flock`` on ``<lock dir>/domain-<netns>-<d>.lock``, taken before anything starts and
held for the life of the spawner (the kernel releases it when the process dies, so a crashed
spawner leaves no stale lock). The network namespace is part of the key: namespaces do not
share loopback, so their domains do not collide. Across machines, :func:`probe_command` runs
:mod:`soft_arm.probe` for at most a couple of seconds and reports other arm nodes on the domain.

Standard library only (the probe itself is a separate rclpy process).
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
import tempfile
from pathlib import Path

from common.errors import SoftArmError

__all__ = ["DomainLock", "DomainBusyError", "DomainLease", "lease_domain", "lowest_free_domain", "lock_dir",
           "probe_command", "MAX_DOMAIN_ID"]

MAX_DOMAIN_ID = 232


class DomainBusyError(SoftArmError, RuntimeError):
    """Another arm holds (or answers on) this DDS domain."""


def lock_dir() -> Path:
    """Where the domain locks live (``SOFTARM_LOCK_DIR``, default ``<tmp>/softarm-domains``)."""
    d = Path(os.environ.get("SOFTARM_LOCK_DIR") or Path(tempfile.gettempdir()) / "softarm-domains")
    d.mkdir(mode=0o1777, parents=True, exist_ok=True)
    return d


def _netns() -> str:
    try:
        return str(os.stat("/proc/self/ns/net").st_ino)
    except OSError:
        return "host"


class DomainLock:
    """An exclusive, non-blocking lock on one DDS domain of this machine's network namespace.

    Parameters
    ----------
    domain_id : int
    owner : dict, optional
        Written into the lock file (pid, run directory), for the message of the next spawner.
    """

    def __init__(self, domain_id: int, owner: dict | None = None):
        self.domain_id = int(domain_id)
        self.path = lock_dir() / f"domain-{_netns()}-{self.domain_id}.lock"
        self.owner = owner or {}
        self._fd = None

    def try_acquire(self) -> bool:
        """Take the lock; False if another process holds it."""
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), **self.owner}).encode())
        self._fd = fd
        return True

    def holder(self) -> dict:
        """What the current holder wrote (empty if unreadable)."""
        try:
            return json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            return {}

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def lowest_free_domain(exclude=()) -> int | None:
    """The lowest domain id whose lock is free on this machine (None if all 0..232 are taken)."""
    for d in range(MAX_DOMAIN_ID + 1):
        if d in exclude:
            continue
        lk = DomainLock(d)
        if lk.try_acquire():
            lk.release()
            return d
    return None


class DomainLease(DomainLock):
    """A claim on a domain id for a future arm, separate from the arm's own :class:`DomainLock`.

    Test suites and benchmarks that start several arms hand each a domain from
    :func:`lease_domain`: the lease (``lease-<netns>-<d>.lock``) keeps two such processes of one
    machine, e.g. two test runs at once, from picking the same id, while the spawner they start
    still takes the domain's own lock.
    """

    def __init__(self, domain_id: int, owner: dict | None = None):
        super().__init__(domain_id, owner)
        self.path = lock_dir() / f"lease-{_netns()}-{self.domain_id}.lock"


def lease_domain(first: int = 100, last: int = MAX_DOMAIN_ID, owner: dict | None = None) -> DomainLease:
    """Lease the next domain id in [first, last] that no lease and no running arm holds.

    The ids are taken in turn (the search starts after the id this machine leased last, and wraps),
    not lowest first: a process of the previous arm that is still going away (a participant lease
    not yet expired, a port file's stale entries) is then on another domain than the next arm.
    Returns the held :class:`DomainLease` (release it, or let the process exit). Raises
    :class:`DomainBusyError` if every id in the range is taken.
    """
    first, last = int(first), int(last)
    ids = list(range(first, last + 1))
    turn = lock_dir() / f"lease-{_netns()}-next"
    fd = os.open(turn, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)      # one leaser at a time reads and moves the turn
        try:
            start = int(os.read(fd, 16).decode() or first)
        except ValueError:
            start = first
        k = ids.index(start) if start in ids else 0
        for d in ids[k:] + ids[:k]:
            lease = DomainLease(d, owner)
            if not lease.try_acquire():
                continue
            arm = DomainLock(d)
            if arm.try_acquire():
                arm.release()
                os.lseek(fd, 0, os.SEEK_SET)
                os.ftruncate(fd, 0)
                os.write(fd, str(d + 1 if d < last else first).encode())
                return lease
            lease.release()
    finally:
        os.close(fd)
    raise DomainBusyError(f"every domain id in [{first}, {last}] is leased or runs an arm on this machine")


def probe_command(timeout_s: float, only=None) -> list:
    """The argv of the graph probe (run with the graph's DDS environment; ``only``: count just these nodes)."""
    return [sys.executable, "-m", "soft_arm.probe", "--timeout", repr(float(timeout_s))] + (
        ["--only", *only] if only is not None else [])
