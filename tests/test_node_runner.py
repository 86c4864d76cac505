"""``soft_arm.runtime.run_node``, the one life of every node process: exit statuses, a refusal in
one line, results written before teardown, and the stop-signal handler.

Each case runs in its own process (teardown ends it with ``os._exit``). The nodes are stand-ins
(an executor only holds them), so no DDS participant is made.
"""

import subprocess
import textwrap

import pytest

from graph_fixtures import PY, ROOT, node_env

PRELUDE = textwrap.dedent('''
    import os, signal, sys, time
    import rclpy
    from common.errors import GainFileError, ParameterError
    from soft_arm.runtime import run_node

    class Fake:
        def __init__(self, name):
            self.name = name
        def destroy_node(self):
            print(f"destroyed {self.name}", flush=True)

    def finish(run):
        print(f"finish {[n.name for n in run.nodes]} rc={run.rc} ok={rclpy.ok()}", flush=True)
''')


def _run(body: str):
    r = subprocess.run([PY, "-c", PRELUDE + textwrap.dedent(body)], cwd=ROOT, env=node_env(),
                       capture_output=True, text=True, timeout=60)
    return r.returncode, r.stdout.splitlines(), r.stderr


def test_a_refused_construction_is_one_line_and_status_2():
    rc, out, err = _run('''
        def make():
            raise ParameterError("/arm/x: rate", -1.0, "must be > 0")
        sys.exit(run_node(make, lambda run: 0, args=["x"], executor="single", finish=finish, name="/arm/x"))
    ''')
    assert rc == 2
    assert err.strip().splitlines() == ["error: /arm/x: /arm/x: rate=-1.0: must be > 0"]
    assert out == []     # no node was made: nothing to finish or destroy


def test_nodes_made_before_a_refusal_are_finished_then_destroyed():
    rc, out, err = _run('''
        def make():
            yield Fake("a")
            yield Fake("b")
            raise GainFileError("segment_03.yaml", "k_w", "missing")
        sys.exit(run_node(make, lambda run: 0, args=["x"], executor="single", finish=finish))
    ''')
    assert rc == 2, err
    assert "error: segment_03.yaml: k_w: missing" in err
    assert out == ["finish ['a', 'b'] rc=2 ok=True", "destroyed a", "destroyed b"]


def test_a_crash_is_status_1_with_the_traceback_and_results_still_written_first():
    rc, out, err = _run('''
        def spin(run):
            raise ZeroDivisionError("injected")
        sys.exit(run_node(lambda: Fake("a"), spin, args=["x"], executor="single", finish=finish))
    ''')
    assert rc == 1
    assert "Traceback" in err and "ZeroDivisionError: injected" in err
    assert out == ["finish ['a'] rc=1 ok=True", "destroyed a"]


@pytest.mark.parametrize("finish_fails", [False, True])
def test_the_status_of_spin_is_kept_and_a_failing_finish_does_not_change_it(finish_fails):
    rc, out, err = _run(f'''
        def bad_finish(run):
            raise OSError("disk full")
        sys.exit(run_node(lambda: Fake("a"), lambda run: 4, args=["x"], executor="single",
                          finish=bad_finish if {finish_fails} else finish))
    ''')
    assert rc == 4, err
    assert out[-1] == "destroyed a"
    if finish_fails:
        assert "OSError: disk full" in err


def test_a_failing_finish_after_a_clean_run_is_status_1():
    rc, out, err = _run('''
        def bad_finish(run):
            raise OSError("disk full")
        sys.exit(run_node(lambda: Fake("a"), lambda run: 0, args=["x"], executor="single", finish=bad_finish))
    ''')
    assert rc == 1 and "OSError: disk full" in err
    assert out == ["destroyed a"]


def test_a_stop_signal_shuts_the_context_down_and_is_a_clean_stop():
    rc, out, err = _run('''
        def spin(run):
            os.kill(os.getpid(), signal.SIGTERM)
            t_end = time.monotonic() + 10.0
            while rclpy.ok() and time.monotonic() < t_end:
                time.sleep(0.01)
            return 0 if not rclpy.ok() else 7
        sys.exit(run_node(lambda: Fake("a"), spin, args=["x"], executor="single", finish=finish,
                          stop_signals=(signal.SIGTERM,)))
    ''')
    assert rc == 0, err
    assert out == ["finish ['a'] rc=0 ok=False", "destroyed a"]


def test_a_graceful_node_ends_its_loop_with_the_context_up_then_it_goes_down():
    """``graceful_s``: the first stop signal only asks the loop to end (``stop_requested``), so that
    ``finish`` still has a live context (the simulator's final run state); the context goes down
    ``graceful_s`` later by itself."""
    rc, out, err = _run('''
        from soft_arm.runtime import stop_requested
        def spin(run):
            os.kill(os.getpid(), signal.SIGINT)
            t_end = time.monotonic() + 10.0
            while not stop_requested() and time.monotonic() < t_end:
                time.sleep(0.01)
            print(f"loop ended: stop={stop_requested()} ok={rclpy.ok()}", flush=True)
            return 0
        def slow_finish(run):
            finish(run)
            t_end = time.monotonic() + 10.0
            while rclpy.ok() and time.monotonic() < t_end:
                time.sleep(0.01)
            print(f"context down: {not rclpy.ok()}", flush=True)
        sys.exit(run_node(lambda: Fake("a"), spin, args=["x"], executor="single", finish=slow_finish,
                          stop_signals=(signal.SIGINT,), graceful_s=0.5))
    ''')
    assert rc == 0, err
    assert out == ["loop ended: stop=True ok=True", "finish ['a'] rc=0 ok=True", "context down: True", "destroyed a"]


def test_a_second_stop_signal_shuts_a_graceful_node_down_at_once():
    rc, out, err = _run('''
        from soft_arm.runtime import stop_requested
        def spin(run):
            os.kill(os.getpid(), signal.SIGINT)
            t_end = time.monotonic() + 10.0
            while not stop_requested() and time.monotonic() < t_end:
                time.sleep(0.01)
            t0 = time.monotonic()
            os.kill(os.getpid(), signal.SIGINT)
            while rclpy.ok() and time.monotonic() < t_end:
                time.sleep(0.01)
            print(f"down after the second signal: {not rclpy.ok() and time.monotonic() - t0 < 5.0}", flush=True)
            return 0
        sys.exit(run_node(lambda: Fake("a"), spin, args=["x"], executor="single", finish=finish,
                          stop_signals=(signal.SIGINT,), graceful_s=30.0))
    ''')
    assert rc == 0, err
    assert out == ["down after the second signal: True", "finish ['a'] rc=0 ok=False", "destroyed a"]


def test_an_interrupt_keeps_the_status_set_so_far():
    rc, out, err = _run('''
        def spin(run):
            run.rc = 5
            raise KeyboardInterrupt
        sys.exit(run_node(lambda: Fake("a"), spin, args=["x"], executor="single", finish=finish))
    ''')
    assert rc == 5, err
    assert out == ["finish ['a'] rc=5 ok=True", "destroyed a"]


TIGHT_LOOP = textwrap.dedent('''
    import signal, sys
    import rclpy
    from soft_arm.runtime import install_stop_signals
    rclpy.init()
    install_stop_signals((signal.SIGINT,))
    print("ready", flush=True)
    while rclpy.ok():          # the main thread is inside Context.ok(), holding its lock, most of the time
        pass
    print("stopped", flush=True)
''')


def test_a_stop_signal_during_a_tight_ok_loop_never_deadlocks():
    """SIGINT lands while the main thread holds the context's lock in ``ok()``: the handler must not
    take that lock on the signalled thread. (A handler that calls ``rclpy.try_shutdown`` itself hung
    in 10 of 15 such rounds here.)"""
    import random
    import signal
    import time
    rng = random.Random(7)
    hung = []
    for r in range(8):
        p = subprocess.Popen([PY, "-c", TIGHT_LOOP], cwd=ROOT, env=node_env(), stdout=subprocess.PIPE, text=True)
        try:
            assert p.stdout.readline().strip() == "ready"
            time.sleep(rng.uniform(0.0, 0.02))
            p.send_signal(signal.SIGINT)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                hung.append(r)
                continue
            assert p.returncode == 0 and p.stdout.read().strip() == "stopped"
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert hung == [], f"rounds {hung} deadlocked after SIGINT"


def test_drain_stops_at_the_first_spin_that_ran_no_callback():
    from soft_arm.runtime import drain

    class Ex:
        def __init__(self, queued):
            self.queued, self.spins, self.ran = queued, 0, 0

        def spin_once(self, timeout_sec):
            self.spins += 1
            if self.queued:
                self.queued -= 1
                self.ran += 1
    ex = Ex(3)
    drain(ex, 50, lambda: True, lambda: ex.ran)
    assert (ex.ran, ex.spins) == (3, 4)              # three callbacks, then one empty spin
    ex = Ex(100)
    drain(ex, 10, lambda: True, lambda: ex.ran)
    assert ex.spins == 10                            # bounded
    ex = Ex(0)
    drain(ex, 10, lambda: True)                      # without a count: every spin, as before
    assert ex.spins == 10
