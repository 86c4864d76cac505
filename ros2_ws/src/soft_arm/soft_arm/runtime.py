"""Process plumbing shared by the node executables: executor loop, stack dumps, clean exit.

:func:`run_node` pins numpy's BLAS to one thread first (``common.blas.pin_blas``; the spawner
also starts every node with the variables set, so its nodes' BLAS loads with one thread).
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
import time
import traceback

from arm.node_params import validate_all
from common.blas import pin_blas
from common.errors import SoftArmError
from soft_arm.dds import TLS_RETRY_PAUSE_S, profile_uses_tls

__all__ = ["make_executor", "declare_from_schema", "crash_status", "exit_soon",
           "shutdown_watchdog", "teardown", "stamp_ns", "spin_once", "drain", "on_stop_signal", "install_stop_signals",
           "stop_requested",
           "NodeRun", "run_node"]


def make_executor(kind: str, context=None):
    """An executor driven by :func:`spin_once` loops.

    ``events`` is rclpy.experimental.EventsExecutor (about 3x cheaper per message here; in this
    wheel its ``spin()`` runs no callbacks, but ``spin_once()`` does); ``single`` is the
    SingleThreadedExecutor.
    """
    if kind == "events":
        # rclpy: loaded when a node process starts (importing the runner loads no ROS)
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == "single":
        # rclpy: loaded when a node process starts (importing the runner loads no ROS)
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor={kind!r}: expected 'events' or 'single'")


def declare_from_schema(node, schema) -> dict:
    """Declare a node's parameters from an ``arm.node_params`` schema and validate them.

    Every parameter is read-only and dynamically typed (so that ``-p timeout:=1`` reaches the
    validator instead of an rclpy type error), with its description and constraint in the
    descriptor (``ros2 param describe``). Returns name -> validated value; raises
    ``common.errors.ParameterError`` naming the node and the first bad parameter.
    """
    # rclpy: loaded when a node process starts (importing the runner loads no ROS)
    from rcl_interfaces.msg import ParameterDescriptor
    values = {}
    for p in schema:
        d = ParameterDescriptor(description=p.description, read_only=True, dynamic_typing=True,
                                additional_constraints=p.constraint())
        v = node.declare_parameter(p.name, p.default, d).value
        values[p.name] = list(v) if not isinstance(v, (str, int, float, bool, type(None))) else v
    return validate_all(schema, values, f"{node.get_fully_qualified_name()}: ")


def crash_status(ok) -> int:
    """The exit status of a node's main after an unexpected exception: 1 with the traceback in the
    log, unless the context was already shut down (``ok()`` False): a stop signal that lands while
    a publish or a spin is under way makes rclpy raise ("context is invalid"), and that is a
    clean stop (0)."""
    if not ok():
        print(f"stopped during an rclpy call: {sys.exc_info()[1]}", file=sys.stderr)
        return 0
    traceback.print_exc()
    return 1


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def exit_soon(code: int, grace_s: float = 3.0) -> None:
    """Arm a watchdog that ends the process with ``code`` if teardown hangs.

    With the EventsExecutor, node and context teardown occasionally hung on Ctrl-C (3 of ~30
    processes in a prototype); the results are written before teardown starts, so cutting it
    short loses nothing.
    """
    t = threading.Timer(grace_s, os._exit, args=(code,))
    t.daemon = True
    t.start()


def teardown(nodes, code: int, grace_s: float = 3.0) -> None:
    """End the process with ``code`` once its results are written: never raises, never returns.

    Every step of rclpy's teardown has been seen to fail or hang here when a stop signal arrives:
    ``try_shutdown`` raced the signal handler's own shutdown of the context (RCLError "rcl_shutdown
    already called", 2 of 20 runs at N = 10) and an occasional process hung past SIGTERM. So:
    further stop signals are ignored, each step is guarded, the Python watchdog of
    :func:`exit_soon` covers a hang that leaves the GIL free, faulthandler's C watchdog one that
    does not (status 1 and every thread's stack in the log), and the process ends with
    ``os._exit`` instead of interpreter finalisation, whose destructors of DDS objects are the
    last place left to hang.
    """
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except (ValueError, OSError):   # not the main thread
            pass
    exit_soon(code, grace_s)
    # The C watchdog (a hang that holds the GIL, in rclpy's context shutdown) allows a TLS
    # transport's pause after a failed handshake (soft_arm.dds.TLS_RETRY_PAUSE_S): measured, 2 of
    # 14 three-host TLS runs ended a segment with status 1 here ("Handshake failed: Connection
    # reset by peer" in its log, then this watchdog at 5 s), after a complete run.
    faulthandler.dump_traceback_later(grace_s + 2.0 + (TLS_RETRY_PAUSE_S + 1.0 if profile_uses_tls() else 0.0),
                                      exit=True, file=sys.stderr)
    import rclpy  # rclpy: loaded when a node process starts (importing the runner loads no ROS)
    for node in nodes:
        try:
            node.destroy_node()
        except Exception as e:  # noqa: BLE001  (teardown must reach os._exit)
            print(f"warning: destroying {getattr(node, 'get_name', lambda: '?')()}: {e}", file=sys.stderr)
    try:
        rclpy.try_shutdown()
    except Exception:  # noqa: BLE001  (the signal handler shut the context down first)
        pass
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def shutdown_watchdog(ok, finish, code, grace_s: float = 3.0, poll_s: float = 0.1) -> threading.Thread:
    """Daemon thread that ends the process ``grace_s`` after the context stops being ``ok()``.

    :func:`exit_soon` covers a hang in teardown, but only once the main thread reaches it; a
    process whose main thread stays inside the executor after SIGINT (seen in 1 of 41 processes
    in some N = 40 runs) never gets there. This thread does not depend on the main thread: once
    rclpy's signal handler has shut the context down it waits ``grace_s``, calls ``finish()``
    (writing results: it must be safe to run twice) and exits with ``code()``.
    """
    def run():
        while ok():
            time.sleep(poll_s)
        time.sleep(grace_s)
        try:
            finish()
        finally:
            os._exit(code())

    t = threading.Thread(target=run, name="shutdown-watchdog", daemon=True)
    t.start()
    return t


def spin_once(ex, timeout_sec, ok, on_error=None) -> bool:
    """One ``ex.spin_once``; False once the context is shut down.

    The EventsExecutor of this wheel sometimes raises ``RuntimeError`` ("Unable to convert call
    argument ...") for a callback caught mid-shutdown by SIGINT; during shutdown that is the end of
    the loop, otherwise it is reported through ``on_error`` and the node goes on.
    """
    try:
        ex.spin_once(timeout_sec=timeout_sec)
    except RuntimeError as e:
        if not ok():
            return False
        if on_error is not None:
            on_error(e)
    return ok()


def drain(ex, max_events: int, ok, count=None) -> None:
    """Run up to ``max_events`` callbacks that are already queued, without waiting.

    Called before a timeout is declared: a process starved of CPU (BENCHMARKS.md, "Measurements
    behind the code") wakes up with the awaited messages already queued, and must look at them
    before calling their sender silent. ``count()`` (callbacks run so far) stops it at the first
    spin that ran none: an empty queue costs one spin, not ``max_events``.
    """
    seen = None if count is None else count()
    for _ in range(max_events):
        if not spin_once(ex, 0.0, ok):
            return
        if count is not None:
            now = count()
            if now == seen:
                return
            seen = now


def _shutdown_context():
    import rclpy  # rclpy: loaded when a node process starts (importing the runner loads no ROS)
    try:
        rclpy.try_shutdown()
    except Exception:  # noqa: BLE001  (already shut down by the other stop signal a moment earlier)
        pass


#: Set by the first stop signal of a node that stops gracefully (``install_stop_signals(...,
#: graceful_s=...)``): its loop ends at its next check, with the context still up, so that it can
#: still say so on the graph; the context is shut down ``graceful_s`` later or at a second signal.
_STOP = threading.Event()
_GRACE = {"s": None}


def stop_requested() -> bool:
    """A stop signal has come (a graceful node's loop ends at its next check)."""
    return _STOP.is_set()


def _on_stop():
    if _GRACE["s"] is None or _STOP.is_set():
        threading.Thread(target=_shutdown_context, name="stop-signal", daemon=True).start()
        return
    _STOP.set()
    timer = threading.Timer(_GRACE["s"], _shutdown_context)
    timer.daemon = True
    timer.start()


def on_stop_signal(*_):
    """Handler for SIGINT/SIGTERM that shuts the rclpy context down instead of raising.

    The node's loop then ends where it next checks ``ok()`` (the simulator at a step boundary, so
    the bag never holds a step's ``/clock`` without all of its sensors), and its results are
    written before :func:`teardown`. rclpy's own SIGTERM handling would end the process at once.

    The shutdown runs on a thread of its own, never in the handler: the handler runs on the main
    thread between two bytecodes, possibly while that thread holds the context's non-reentrant
    lock (inside ``Context.ok()``), and ``try_shutdown`` takes the same lock, so calling it here
    deadlocked the process (seen once). The thread waits for the lock until the main thread has
    let it go.

    A graceful node (:func:`install_stop_signals` with ``graceful_s``): the watcher alone counts
    the signals (one byte each on the wakeup fd; this handler would see the same ones again).
    """
    if _GRACE["s"] is None:
        _on_stop()


def install_stop_signals(signals, graceful_s: float | None = None) -> None:
    """Make ``signals`` stop the node: :func:`on_stop_signal` as their handler, and a watcher.

    The Python handler alone is not enough: with the main thread in rclpy's calls back to back
    (``while rclpy.ok(): ...``), a SIGINT was seen never to reach it (about 1 round in 40 beside
    two busy processes; the interpreter never ran the pending handler, with or without rclpy's own
    signal handling). The C-level handler still writes the signal's number to Python's wakeup fd,
    so a daemon thread blocked on that pipe starts the same shutdown. Main thread only.

    ``graceful_s`` (s, optional): the first signal asks the node's loop to end
    (:func:`stop_requested`) and shuts the context down only that long after, or at a second
    signal; the loop's owner can still publish its last word (the simulator's final run state,
    which the segments on other hosts wait for).
    """
    wanted = {int(s) for s in signals}
    if not wanted:
        return
    _GRACE["s"] = None if graceful_s is None else float(graceful_s)
    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    for sig in wanted:
        signal.signal(sig, on_stop_signal)

    def watch():
        while True:
            data = os.read(r, 64)
            if not data:
                return
            for sig in data:
                if sig in wanted:
                    _on_stop()
    threading.Thread(target=watch, name="stop-signal-watch", daemon=True).start()


class NodeRun:
    """One node process under :func:`run_node`: its nodes, its executor and its exit status so far.

    ``spin`` and ``finish`` may set :attr:`rc`; a stop signal or an interrupt keeps the value set.
    """

    def __init__(self):
        self.nodes = []
        self.ex = None
        self.rc = 0

    @property
    def node(self):
        """The first (usually the only) node."""
        return self.nodes[0]


def run_node(factory, spin, *, args=None, executor="events", finish=None, stop_signals=(), name=None,
             graceful_s: float | None = None) -> int:
    """The life of a node process: init, construct, spin, write results, tear down.

    Parameters
    ----------
    factory : callable
        ``factory()`` returns a node or an iterable of nodes. A generator is taken one node at a
        time, so the nodes made before a refusal are still finished and destroyed.
    spin : callable
        ``spin(run: NodeRun) -> int | None``: the node's loop on ``run.ex``; returns the exit
        status (None: keep ``run.rc``).
    args : list of str, optional
        The command line for ``rclpy.init``.
    executor : str or callable
        ``events`` or ``single`` (:func:`make_executor`), or ``executor(first_node)`` giving one.
    finish : callable, optional
        ``finish(run)`` writes the results once the loop has ended, however it ended (also after a
        crash; not when no node was made), before :func:`teardown`. It may change ``run.rc``; an
        exception in it is printed and makes the status at least 1.
    stop_signals : tuple of signal numbers
        Signals whose handler becomes :func:`on_stop_signal` (after ``rclpy.init``).
    name : str, optional
        Prefix of the refusal line (``error: NAME: reason``).
    graceful_s : float, optional
        A first stop signal only asks ``spin`` to end (:func:`stop_requested`); the context is shut
        down that many seconds later, or at a second signal (:func:`install_stop_signals`).

    Returns
    -------
    int
        The exit status: 0 a clean stop (SIGINT, a stop signal, or ``spin`` returned 0); 2 the
        construction was refused (a ``SoftArmError`` or ``OSError``: one line on stderr); 1 a crash
        (:func:`crash_status`: the traceback in the log); else what ``spin`` or ``finish`` set.
        In practice :func:`teardown` ends the process with it (``os._exit``) before it returns.
    """

    pin_blas()      # 41 node processes on 2 cores: one BLAS thread each (common/blas.py)

    import rclpy  # rclpy: loaded when a node process starts (importing the runner loads no ROS)
    import rclpy.executors

    # SIGUSR1 dumps every thread's Python stack to stderr (the node's log) from a C handler that
    # does not need the GIL: the spawner asks for it before it SIGKILLs a process that did not
    # stop, so a hang in teardown leaves a trace of where it was.
    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True, chain=False)
    rclpy.init(args=args)
    install_stop_signals(stop_signals, graceful_s)
    run = NodeRun()
    try:
        try:
            made = factory()
            for node in (made if isinstance(made, (list, tuple)) or hasattr(made, "__next__") else [made]):
                run.nodes.append(node)
        except (SoftArmError, OSError) as e:
            print(f"error: {name}: {e}" if name else f"error: {e}", file=sys.stderr)
            run.rc = 2
            return run.rc
        run.ex = make_executor(executor(run.node) if callable(executor) else executor)
        for node in run.nodes:
            run.ex.add_node(node)
        try:
            rc = spin(run)
            if rc is not None:
                run.rc = int(rc)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            pass
        return run.rc
    except Exception:  # noqa: BLE001  (a crash, or a stop under an rclpy call: crash_status)
        run.rc = crash_status(rclpy.ok)
        return run.rc
    finally:
        if finish is not None and run.nodes:
            try:
                finish(run)
            except Exception:  # noqa: BLE001  (teardown must still run)
                traceback.print_exc()
                run.rc = run.rc or 1
        teardown(run.nodes, run.rc)
