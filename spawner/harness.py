"""Start an arm from Python and wait for it: what the graph tests and the benchmarks share.

Gains for a given N (hand-made or designed, cached per user) and a spawned arm.
``spawned_arm`` starts ``scripts/spawn.py`` as a subprocess (so its signal handling and cleanup
are the real ones), waits until the simulator is stepping, yields a handle, and stops the arm on
exit (SIGINT to the spawner, which stops its nodes; SIGKILL to the spawner's process group if it
does not finish in time). For example::

    from spawner.harness import spawned_arm
    with spawned_arm(n=10, duration=0) as arm:
        subprocess.run(["ros2", "node", "list"], env={**os.environ, **arm.env})

``domain_id=None`` (the default) leases a free domain id for the arm (:func:`domain_lease`), so
two test runs on one machine never share a domain; pass an id only where the id is the subject.
The graph probe is off (``--probe-timeout 0``) unless ``extra_args`` sets it.

Signature (kept stable): ``spawned_arm(n=10, domain_id=None, mode="lockstep"|"realtime",
duration=..., extra_args=(), gains_dir=None, out_dir=None, wait_running=True, start_timeout=90)``.
The handle has ``.env`` (the variables a client needs: ROS_DOMAIN_ID, RMW_IMPLEMENTATION,
FASTRTPS_DEFAULT_PROFILES_FILE, ROS_AUTOMATIC_DISCOVERY_RANGE, ...), ``.gains_dir``,
``.out_dir``, ``.proc`` (Popen of the spawner), ``.spawn_state()`` (spawn.json: pids, starts),
``.wait(timeout)`` -> exit status, ``.stop()`` -> exit status, ``.output()`` -> (stdout, stderr).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common.blas import one_thread_env
from common.pythonpath import child_pythonpath
from sim.params import ModelSpec
from spawner import PKG_SRC, ROOT
from spawner.main import main
from synthesis.defaults import DEFAULT_METHOD
from synthesis.gains import FORMAT_VERSION, write_gain_dir
from soft_arm.domain import lease_domain

SPAWN = ROOT / "scripts" / "spawn.py"
PY = sys.executable
_GAIN_CACHE = Path(tempfile.gettempdir()) / f"softarm-test-gains-{os.getuid()}"

__all__ = ["PY", "ROOT", "SPAWN", "PKG_SRC",
           "spawned_arm", "gains_for", "synthesized_gains", "handmade_gain_matrix", "ArmHandle", "node_env",
           "domain_lease", "spawn_in_process"]


def spawn_in_process(capsys, *args):
    """``spawner.main.main(args)`` in the test process, as a CompletedProcess (for refusals).

    A refusal happens before any child process starts, so the spawner's own ``main`` in-process
    gives the same status and the same one line on stderr as ``scripts/spawn.py`` (which only
    calls it) at a fraction of a subprocess's start-up.
    """
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(["scripts/spawn.py", *map(str, args)], rc, out, err)


@contextlib.contextmanager
def domain_lease():
    """A DDS domain id no other test run or arm of this machine uses, held for the ``with`` block."""
    lease = lease_domain(owner={"by": "tests", "pid": os.getpid()})
    try:
        yield lease.domain_id
    finally:
        lease.release()


def node_env(extra=None) -> dict:
    """os.environ with the project and the package source on PYTHONPATH and BLAS pinned."""
    env = dict(os.environ)
    env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
    env.update(one_thread_env())
    env.update(extra or {})
    return env


def handmade_gain_matrix(n: int) -> np.ndarray:
    """A stabilising tridiagonal K = [K1 K2] with non-zero neighbour terms (exercises every term).

    K1 = tridiag(-1, -10, -1), K2 = tridiag(-0.5, -10, -0.5): u_i = -10 w_i - 10 v_i minus small
    neighbour couplings; diagonally dominant, so the closed loop is stable at 100 Hz for any N.
    """
    K1 = -10.0 * np.eye(n) - 1.0 * (np.eye(n, k=1) + np.eye(n, k=-1))
    K2 = -10.0 * np.eye(n) - 0.5 * (np.eye(n, k=1) + np.eye(n, k=-1))
    return np.hstack([K1, K2])


def gains_for(n: int, out=None, *, spec=None, rate_hz: float = 100.0, K=None) -> Path:
    """Write :func:`handmade_gain_matrix` as a gain directory (synthesis.gains.write_gain_dir).

    report.json holds what the check verb cannot recompute for these hand-made gains only
    minimally; spawn with ``--skip-check`` (the spawner then validates with read_gain_dir).
    """
    spec = spec or ModelSpec(n=n)
    out = Path(out) if out else _GAIN_CACHE / f"handmade_n{n}_{spec.hash[7:19]}"
    out.parent.mkdir(parents=True, exist_ok=True)
    if not (out / "K.npz").exists():
        write_gain_dir(out, handmade_gain_matrix(n) if K is None else K, model_hash=spec.hash, bc=spec.bc,
                       rate_hz=rate_hz,
                       method="handmade", gamma_objective=float("inf"), gamma_paper_plant=float("inf"),
                       report={"n": n, "method": "handmade", "note": "test gains, not certified"})
    return out


def synthesized_gains(n: int) -> Path:
    """Gains designed by ``python -m synthesis`` for N (cached per user)."""
    # Keyed by the model hash, the default method and the format, so a changed model or default
    # never meets stale cached gains.
    out = _GAIN_CACHE / f"synth_n{n}_{DEFAULT_METHOD}_f{FORMAT_VERSION}_{ModelSpec(n=n).hash[7:19]}"
    if not (out / "K.npz").exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        r = subprocess.run([PY, "-m", "synthesis", "--n", str(n), "--out", str(out), "--no-figures", "--quiet"],
                           cwd=ROOT, env=node_env(), capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            raise RuntimeError(f"synthesis for N={n} failed: {r.stderr.strip()[-500:]}")
    return out


class ArmHandle:
    """A running spawner (see module docstring)."""

    def __init__(self, proc, out_dir: Path, gains_dir: Path):
        self.proc = proc
        self.out_dir = out_dir
        self.gains_dir = gains_dir
        self.env = {}
        self._out = None

    def spawn_state(self) -> dict:
        try:
            return json.loads((self.out_dir / "spawn.json").read_text())
        except (OSError, ValueError):
            return {}

    def running(self) -> bool:
        return (self.out_dir / "started.json").exists()

    def wait(self, timeout: float) -> int:
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._kill()
            raise
        return self.proc.returncode

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.wait(timeout)

    def _kill(self):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)

    def output(self):
        if self._out is None and self.proc.poll() is not None:
            out, err = self.proc.communicate()
            self._out = (out, err)
        return self._out or ("", "")

    def summary(self) -> dict:
        return json.loads((self.out_dir / "summary.json").read_text())


@contextlib.contextmanager
def spawned_arm(n: int = 10, domain_id: int | None = None, mode: str = "lockstep", duration: float = 2.0,
                extra_args=(), gains_dir=None, out_dir=None, wait_running: bool = True,
                start_timeout: float = 90.0):
    """Spawn an arm with scripts/spawn.py; yields an :class:`ArmHandle`; stops it on exit."""
    if domain_id is None:
        with domain_lease() as d:
            with spawned_arm(n, d, mode, duration, extra_args, gains_dir, out_dir, wait_running,
                             start_timeout) as arm:
                yield arm
        return
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix=f"softarm-run-n{n}-")
        out_dir = Path(tmp.name) / "run"
    out_dir = Path(out_dir)
    if gains_dir is None:
        gains_dir = gains_for(n)
        extra_args = ("--skip-check",) + tuple(extra_args)
    if not any(str(a).startswith("--probe-timeout") for a in extra_args):
        # The leased domain is free on this machine; the 2 s look for other machines' arms on it
        # is the subject of its own tests (test_graph_safety), not of every graph test.
        extra_args = ("--probe-timeout", "0") + tuple(extra_args)
    argv = [PY, str(SPAWN), "--n", str(n), "--gains", str(gains_dir), "--mode", mode, "--duration", str(duration),
            "--domain-id", str(domain_id), "--out", str(out_dir), *map(str, extra_args)]
    proc = subprocess.Popen(argv, cwd=ROOT, env=node_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    arm = ArmHandle(proc, out_dir, Path(gains_dir))
    try:
        t0 = time.monotonic()
        while wait_running and not arm.running():
            if proc.poll() is not None:
                break
            if time.monotonic() - t0 > start_timeout:
                raise TimeoutError(f"arm of N={n} not running after {start_timeout} s")
            time.sleep(0.1)
        arm.env = dict(arm.spawn_state().get("env", {}))
        yield arm
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                arm._kill()
                proc.wait(timeout=5)
        arm.output()
        if tmp is not None:
            tmp.cleanup()
