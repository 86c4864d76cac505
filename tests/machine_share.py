"""How the test modules share the machine when ``make test`` runs them on two workers (pytest-xdist).

Two rules, both per test module, so that a module's fixtures (an arm started once for the module)
are built and used on one worker:

* Each module is one unit of work of a worker (``--dist loadscope`` with :func:`module_scheduler`);
  the modules marked ``netns`` (network namespaces of fixed names; their files are named
  ``test_graph_multihost*``, which :func:`check_netns_name` holds to) are one unit together,
  run one after the other.
* A module marked ``quiet`` asserts the timing of a real-time run (late periods, a recovery
  within a deadline): it runs while no other module does. The others share the machine. A
  turnstile keeps a waiting quiet module from being passed by a stream of sharing ones.

The waits are taken outside each test's timeout (an outer ``pytest_runtest_protocol`` wrapper).
Without xdist (a module run by hand) nothing here applies.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

__all__ = ["parallel", "module_of", "scope_of", "check_netns_name", "module_scheduler", "order", "ModuleShare"]


def parallel() -> bool:
    """True in an xdist worker."""
    return bool(os.environ.get("PYTEST_XDIST_WORKER"))


def _rank(item) -> int:
    # Longest first, so that the last module to start is a short one: the namespace group
    # (~4 min), then the slow and ROS modules, then the rest.
    if item.get_closest_marker("netns"):
        return 0
    if item.get_closest_marker("slow") or item.get_closest_marker("quiet"):
        return 1
    return 2 if item.get_closest_marker("ros") else 3


NETNS_MODULES = "test_graph_multihost"      # file-name prefix of the modules marked netns


def module_of(nodeid: str) -> str:
    """The module file of test ``nodeid``."""
    return nodeid.split("::", 1)[0]


def scope_of(nodeid: str) -> str:
    """The unit of work of test ``nodeid``: its module, or ``netns`` for the namespace modules."""
    module = module_of(nodeid)
    return "netns" if os.path.basename(module).startswith(NETNS_MODULES) else module


def check_netns_name(item) -> None:
    """A module marked ``netns`` must be named so that the scheduler (which sees node ids only) knows it."""
    marked = item.get_closest_marker("netns") is not None
    if marked != (scope_of(item.nodeid) == "netns"):
        raise ValueError(f"{item.nodeid}: a module is marked netns if and only if its file name starts with "
                         f"{NETNS_MODULES!r}")


def module_scheduler(config, log):
    """xdist's load-by-scope scheduling with :func:`scope_of` as the scope."""
    from xdist.scheduler import LoadScopeScheduling

    class ModuleScheduling(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return scope_of(nodeid)

    return ModuleScheduling(config, log)


def order(items) -> None:
    """Sort the modules longest first (in place, stable)."""
    items.sort(key=_rank)


class ModuleShare:
    """A shared (or, for a ``quiet`` module, exclusive) hold on the machine for one module at a time."""

    def __init__(self, run_id: str):
        d = Path(tempfile.gettempdir()) / f"softarm-tests-{run_id}"
        d.mkdir(exist_ok=True)
        self._gate = os.open(d / "gate", os.O_RDWR | os.O_CREAT, 0o600)
        self._share = os.open(d / "share", os.O_RDWR | os.O_CREAT, 0o600)
        self.module = None

    def enter(self, item) -> None:
        module = module_of(item.nodeid)
        if module == self.module:
            return
        self.leave()
        quiet = item.get_closest_marker("quiet") is not None
        fcntl.flock(self._gate, fcntl.LOCK_EX)     # in turn: a waiting quiet module holds the gate
        try:
            fcntl.flock(self._share, fcntl.LOCK_EX if quiet else fcntl.LOCK_SH)
        finally:
            fcntl.flock(self._gate, fcntl.LOCK_UN)
        self.module = module

    def leave(self) -> None:
        if self.module is not None:
            fcntl.flock(self._share, fcntl.LOCK_UN)
            self.module = None
