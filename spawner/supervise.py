"""Child processes of the graph: start in their own session, die with the spawner, stop in stages;
Fast DDS shared-memory leftovers."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time

__all__ = ["Proc", "stop_all", "child_setup", "check_rt_priority",
           "shm_snapshot", "clean_shm", "ShmTracker", "shm_companions",
           "GRACE_S"]

GRACE_S = 5.0

_libc = None


def child_setup(sched=None):
    """In the child: die with the spawner (no orphans even if the spawner is SIGKILLed); then its
    scheduling (``sched``: ``("fifo", priority)`` or ``("nice", increment)``), set before the exec
    so that every thread the process starts later (DDS's) inherits it."""
    global _libc
    try:
        _libc = _libc or ctypes.CDLL("libc.so.6", use_errno=True)
        _libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass
    if sched is not None:
        try:
            if sched[0] == "fifo":
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(sched[1])))
            else:
                os.nice(int(sched[1]))
        except OSError:
            pass        # checked by the spawner beforehand (check_rt_priority): one line there


def check_rt_priority(priority: int) -> str:
    """'' if this process may use SCHED_FIFO at ``priority``, else the reason (one line)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except PermissionError:
        return "SCHED_FIFO is not permitted here (EPERM: needs root or CAP_SYS_NICE, or an rtprio limit)"
    except OSError as e:
        return f"SCHED_FIFO failed: {e}"
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return ""


class Proc:
    """One child process of the graph."""

    def __init__(self, name, argv, env, log_dir):
        self.name, self.argv, self.env, self.log_dir = name, argv, env, log_dir
        self.popen = None
        self.starts = 0
        self.failures = []       # exit codes of unexpected exits
        self.signalled = False   # we asked it to stop
        self.sched = None        # child_setup's scheduling (--rt-priority)

    def start(self):
        self.starts += 1
        suffix = "" if self.starts == 1 else f".{self.starts}"
        log = open(self.log_dir / f"{self.name}{suffix}.log", "wb")
        self.popen = subprocess.Popen(self.argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True,
                                      preexec_fn=lambda: child_setup(self.sched))
        log.close()
        return self

    @property
    def pid(self):
        return self.popen.pid if self.popen else None

    def poll(self):
        return self.popen.poll() if self.popen else None

    def log_tail(self, lines=5):
        suffix = "" if self.starts <= 1 else f".{self.starts}"
        try:
            text = (self.log_dir / f"{self.name}{suffix}.log").read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


def stop_all(procs, grace=GRACE_S, log=print):
    """SIGINT, then SIGTERM, then SIGKILL after ``grace`` s each; returns names that needed SIGKILL."""
    live = [p for p in procs if p.popen and p.poll() is None]
    killed = []
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
        for p in live:
            p.signalled = True
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        t_end = time.monotonic() + wait
        while live and time.monotonic() < t_end:
            live = [p for p in live if p.poll() is None]
            time.sleep(0.05)
        if not live:
            break
        if sig == signal.SIGTERM:
            killed = [p.name for p in live]
            for p in live:  # stack dump into the node's log (soft_arm.runtime registers SIGUSR1)
                try:
                    os.kill(p.pid, signal.SIGUSR1)
                except ProcessLookupError:
                    pass
            time.sleep(0.5)
            log(f"warning: {', '.join(killed)} did not stop on SIGINT/SIGTERM: SIGKILL (stacks in their logs)")
    for p in procs:
        if p.popen:
            try:
                p.popen.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
    return killed


def _fastdds_name(name: str) -> bool:
    return "fastrtps" in name or "fastdds" in name


def _shm_paths_of(pid) -> set:
    """Paths under /dev/shm that process ``pid`` maps or holds open (empty if it is gone)."""
    used = set()
    try:
        with open(f"/proc/{pid}/maps") as f:
            for line in f:
                if "/dev/shm/" in line:
                    used.add(line.split(None, 5)[-1].strip().removesuffix(" (deleted)"))
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                t = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if t.startswith("/dev/shm/"):
                used.add(t)
    except OSError:
        pass
    return used


def _shm_in_use() -> set:
    """Paths under /dev/shm mapped or open by any process we can inspect."""
    used = set()
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            used |= _shm_paths_of(pid)
    return used


def shm_snapshot() -> set:
    try:
        return set(os.listdir("/dev/shm"))
    except OSError:
        return set()


def shm_companions(name: str) -> set:
    """The files Fast DDS's shared-memory transport makes next to segment or port file ``name``.

    Fast DDS names a segment ``fastrtps_<hex>`` and a port ``fastrtps_port<id>`` (``fastdds_`` in
    newer releases), each with an exclusive-lock file ``<name>_el`` (and a shared one ``<name>_sl``)
    and a port's named semaphore ``sem.<name>_mutex``; a lock file is open only while its owner
    holds the lock, so it may be seen unopened by the watch.
    """
    base = name.removeprefix("sem.").removesuffix("_mutex").removesuffix("_el").removesuffix("_sl")
    return {base, f"{base}_el", f"{base}_sl", f"sem.{base}_mutex"}


class ShmTracker:
    """The Fast DDS files in /dev/shm that this spawner's own processes made.

    /dev/shm is one directory for every network namespace of the machine, so test hosts (and any
    other arm) share it; a file is this spawner's only if it appeared after :meth:`__init__` and
    one of its processes mapped or held it open when :meth:`watch` looked (``/proc/PID/maps`` and
    ``/proc/PID/fd``), or it is such a file's companion (:func:`shm_companions`). A file a child
    made and let go between two looks is not known to be ours, and is left in place.
    """

    def __init__(self):
        self.before = shm_snapshot()
        self.seen = set()        # names (under /dev/shm) our processes mapped or held open

    def watch(self, pids) -> None:
        """Look at what the processes ``pids`` (ours, alive) map and hold open now."""
        for pid in pids:
            if pid is None:
                continue
            for path in _shm_paths_of(pid):
                name = path.removeprefix("/dev/shm/")
                if "/" not in name and _fastdds_name(name) and name not in self.before:
                    self.seen.add(name)

    def ours(self) -> set:
        """Names of the files known to be this spawner's (seen, and their companions)."""
        out = set()
        for name in self.seen:
            out |= shm_companions(name)
        return out

    def clean(self) -> list:
        """Remove the files of :meth:`ours` that no process maps or holds open any more."""
        return clean_shm(self.before, self.ours())


def clean_shm(before: set, ours=None) -> list:
    """Remove Fast DDS shared-memory files that appeared since ``before`` and nobody uses any more.

    ``ours``: only these names (:class:`ShmTracker`); None takes every new file, which is right only
    where nothing else on the machine uses Fast DDS (a tool cleaning up after a killed spawner).
    """
    new = [f for f in shm_snapshot() - before if _fastdds_name(f) and (ours is None or f in ours)]
    if not new:
        return []
    used = _shm_in_use()
    removed = []
    for f in new:
        path = f"/dev/shm/{f}"
        if path in used:
            continue
        try:
            os.unlink(path)
            removed.append(f)
        except OSError:
            pass
    return sorted(removed)
