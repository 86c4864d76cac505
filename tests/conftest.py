"""Test-session settings shared by every test module."""

import os

# Two cores: competing OpenBLAS threads made small eigenvalue problems 10-25x slower here.
# Child processes (nodes, CLIs) inherit these.
from common.blas import one_thread_env as _one_thread_env  # noqa: E402

for _var, _value in _one_thread_env().items():
    os.environ.setdefault(_var, _value)
os.environ.setdefault("MPLBACKEND", "Agg")

# A shell that starts a job in the background (`make test &`) leaves SIGINT ignored, and an
# ignored disposition is inherited through exec: the tests that Ctrl-C a child process would
# then hang. A Python-level handler here is reset to the default in every child at exec.
import signal as _signal  # noqa: E402

if _signal.getsignal(_signal.SIGINT) is _signal.SIG_IGN:
    _signal.signal(_signal.SIGINT, _signal.default_int_handler)


import json as _json  # noqa: E402
import shutil as _shutil  # noqa: E402
import tempfile as _tempfile  # noqa: E402
import time as _time  # noqa: E402
from pathlib import Path as _Path  # noqa: E402

import pytest  # noqa: E402
from hypothesis import settings as _hyp_settings  # noqa: E402

# The property tests' example counts: the full ones under `make test`; `make check` (the quick tier)
# sets SOFTARM_HYPOTHESIS_PROFILE=quick, which caps every count at its max_examples
# (tests/fuzz_budget.py: ``examples(n)``, which the tests' ``@settings`` call).
_hyp_settings.register_profile("quick", max_examples=40)


def pytest_configure(config):
    profile = os.environ.get("SOFTARM_HYPOTHESIS_PROFILE", "default")
    if profile not in ("default", "quick"):
        raise pytest.UsageError(f"SOFTARM_HYPOTHESIS_PROFILE={profile!r}: expected 'default' or 'quick'")
    _hyp_settings.load_profile(profile)


@pytest.fixture(scope="session", autouse=True)
def _private_ros2_daemons():
    """Every ``ros2`` daemon a test starts lives in a private directory and is ended with the session.

    The listings of ``ros2`` start a daemon that would otherwise outlive the tests for its idle
    time (10 min); removing its socket file ends it within a poll period.
    """
    d = _Path(_tempfile.mkdtemp(prefix="ros2lite-daemons-tests-"))
    old = os.environ.get("ROS2LITE_DAEMON_DIR")
    os.environ["ROS2LITE_DAEMON_DIR"] = str(d)
    try:
        yield d
    finally:
        pids = []
        for info in d.glob("daemon-*.json"):
            try:
                pids.append(int(_json.loads(info.read_text())["pid"]))
            except (OSError, ValueError, KeyError):
                pass
        for sock in d.glob("daemon-*.sock"):
            sock.unlink(missing_ok=True)
        t_end = _time.monotonic() + 5.0
        for pid in pids:
            while _time.monotonic() < t_end:
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                _time.sleep(0.05)
            else:
                try:
                    os.kill(pid, _signal.SIGKILL)
                except ProcessLookupError:
                    pass
        if old is None:
            os.environ.pop("ROS2LITE_DAEMON_DIR", None)
        else:
            os.environ["ROS2LITE_DAEMON_DIR"] = old
        _shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def domain_id():
    """A DDS domain id leased for this test alone (no other test run or arm of the machine has it)."""
    from graph_fixtures import domain_lease
    with domain_lease() as d:
        yield d


@pytest.fixture(scope="session")
def rod_compiled():
    """The Cosserat rod's numba kernels, compiled (or loaded from the persistent cache) once per session."""
    from sim.rod import warm_up
    return warm_up()


# -- two workers (make test: pytest-xdist) ------------------------------------------------------
import machine_share as _share  # noqa: E402

_module_share = None


def pytest_xdist_make_scheduler(config, log):
    if config.getvalue("dist") == "loadscope":
        return _share.module_scheduler(config, log)
    return None


def pytest_itemcollected(item):
    _share.check_netns_name(item)


def pytest_collection_modifyitems(config, items):
    if _share.parallel():
        _share.order(items)


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    global _module_share
    if _share.parallel():
        if _module_share is None:
            _module_share = _share.ModuleShare(os.environ.get("PYTEST_XDIST_TESTRUNUID", "run"))
        _module_share.enter(item)
    yield
    if _module_share is not None and (nextitem is None or _share.module_of(nextitem.nodeid)
                                      != _share.module_of(item.nodeid)):
        _module_share.leave()

