"""What the spawner checks and holds before it starts a process: the gains, the domain, the run
directory.

- the gain set: ``python -m synthesis check`` on it (or its design with ``--synthesize``) and, on
  a plan, its digest and rate against the plan's (:func:`check_gains`, :func:`check_plan_gains`);
- the DDS domain: this machine's domain lock (:func:`hold_domain`) and a probe for arm nodes of
  other machines on it (:func:`probe_start`, :func:`probe_finish`);
- the run directory, made only once everything has passed (:func:`prepare_out`).

Every refusal is a SoftArmError with one line (exit status 2); nothing has been started or
written when it is raised.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shlex
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from arm.names import segment_node_fqn
from common.atomic import discard_dir
from common.errors import GainFileError, ParameterError
from common.outputs import write_marker
from common.pythonpath import child_pythonpath
from sim.params import BeamParams
from spawner import CONFIG, ROOT, SPAWN_TOOL
from spawner.plan import gain_digest, profile_kw
from spawner.supervise import child_setup
from spawner.tls import client_files, strip_env
from synthesis.gains import read_gain_dir
from soft_arm.dds import client_env, participants_for, write_profile
from soft_arm.domain import DomainBusyError, DomainLock, lowest_free_domain, probe_command

__all__ = ["default_gains_dir", "synthesis_command", "check_gains", "check_plan_gains", "checked_gains",
           "hold_domain", "run_id", "busy_error", "probe_start", "probe_finish", "prepare_out"]


def default_gains_dir(n: int) -> Path:
    """The gains a run without ``--gains`` uses: the shipped ``ros2_ws/src/soft_arm/config/gains_nN``
    if there is such a set, else ``out/gains_nN`` (where ``--synthesize`` designs them: outside the
    package's source tree, which the next ``make`` would install)."""
    shipped = CONFIG / f"gains_n{n}"
    return shipped if shipped.is_dir() else ROOT / "out" / f"gains_n{n}"


def synthesis_command(spec, out) -> list:
    """The command that designs gains for this model into ``out``."""
    cmd = [sys.executable, "-m", "synthesis", "--n", str(spec.n), "--bc", spec.bc, "--out", str(out)]
    if spec.damping:
        cmd += ["--damping", repr(spec.damping), "--damping-model", spec.damping_model]
    base = BeamParams()
    for f in (f.name for f in dataclasses.fields(BeamParams)):
        if getattr(spec.params, f) != getattr(base, f):
            cmd += [f"--{f}", repr(getattr(spec.params, f))]
    return cmd


def _gains_path(settings, spec) -> Path:
    """The gain directory of the run; designed first with ``--synthesize`` if there is none."""
    path = Path(settings.gains) if settings.gains else default_gains_dir(spec.n)
    if path.is_dir():
        return path
    cmd = synthesis_command(spec, path)
    if not settings.synthesize:
        raise GainFileError(path, "", "no gain directory for this N; make it with: "
                            + " ".join(shlex.quote(c) for c in cmd) + "  (or pass --synthesize)")
    path.parent.mkdir(parents=True, exist_ok=True)
    print(f"synthesising gains: {' '.join(shlex.quote(c) for c in cmd)}", flush=True)
    rc = _run_forwarded(cmd)
    if rc != 0:
        raise GainFileError(path, "", f"synthesis failed with exit status {rc}")
    return path


def _run_forwarded(cmd) -> int:
    """Run ``cmd`` with its output on this process's stdout and stderr; its exit status.

    On a terminal the child writes there itself (its one updating progress line). Otherwise its
    lines pass through this process's streams, which survive a reader that goes away
    (``spawn.py --synthesize ... 2>&1 | head``): a child writing into that closed pipe itself would
    die of it, and the run with it.
    """
    if sys.stdout.isatty() and sys.stderr.isatty():
        return subprocess.run(cmd).returncode
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)

    def pump(src, dst):
        for line in src:
            dst.write(line)
            dst.flush()
    t = threading.Thread(target=pump, args=(p.stderr, sys.stderr), daemon=True)
    t.start()
    pump(p.stdout, sys.stdout)
    t.join()
    return p.wait()


def _check_verb(settings, spec, path: Path) -> None:
    """``python -m synthesis check`` on the gain directory (its summary and warnings printed)."""
    # --no-latency: the latency margin is a design figure (python -m synthesis check prints it), not
    # a start check; it would add about a second to every start.
    cmd = [sys.executable, "-m", "synthesis", "check", str(path), "--n", str(spec.n), "--bc", spec.bc, "--no-latency"]
    r = subprocess.run(cmd + (["--allow-unstable"] if settings.allow_unstable else []), capture_output=True,
                       text=True, env=dict(os.environ, PYTHONPATH=child_pythonpath(os.environ.get("PYTHONPATH"))))
    if r.returncode != 0:
        line = (r.stderr.strip().splitlines() or [f"exit status {r.returncode}"])[-1]
        raise GainFileError(path, "", f"synthesis check failed: {line.removeprefix('error: ')}")
    if not settings.quiet:
        print(f"gains: {r.stdout.strip()}", flush=True)
    for line in r.stderr.strip().splitlines():
        if line.startswith("warning:"):
            print(f"gains: {line}", file=sys.stderr, flush=True)


def check_gains(settings, spec):
    """Run the synthesis check verb on the gain directory; returns the GainSet (exit-2 errors raised)."""
    path = _gains_path(settings, spec)
    if not settings.skip_check:
        _check_verb(settings, spec, path)
    gs = read_gain_dir(path, n=spec.n, model_hash=spec.hash)
    if settings.skip_check and not settings.allow_unstable:
        # The quick path (tests) skips the full certificate, never the stability test.
        from synthesis.sampled import spectral_radius_zoh  # scipy: loaded only where used
        rho = spectral_radius_zoh(spec, gs.K, 1.0 / gs.rate_hz)
        if rho >= 1.0:
            raise GainFileError(path, "", f"the closed loop is unstable at {gs.rate_hz:g} Hz (spectral radius "
                                          f"{rho:.6f}); refused (--allow-unstable runs it)")
    if settings.mode == "realtime" and not settings.actuator_period <= 1.0 / gs.rate_hz:
        # The simulator would refuse it at its start: said here, before anything is started.
        raise ParameterError("--actuator-period", settings.actuator_period,
                             f"must be at most the control period {1.0 / gs.rate_hz:g} s of the gains")
    return gs


def check_plan_gains(settings, gains) -> str:
    """The gain digest (sha256 of K.npz), checked with the rate against the plan's; returns it."""
    digest = gain_digest(gains.path)
    plan = settings.plan
    if plan is None:
        return digest
    if plan.gain_digest and plan.gain_digest != digest:
        raise GainFileError(gains.path / "K.npz", "", f"digest {digest} differs from the plan's "
                            f"gain_digest {plan.gain_digest}")
    if plan.rate is not None and abs(plan.rate - gains.rate_hz) > 1e-9 * plan.rate:
        raise GainFileError(gains.path, "control_rate_hz", f"{gains.rate_hz:g} Hz differs from the plan's rate "
                            f"{plan.rate:g} Hz")
    return digest


def run_id(settings) -> str:
    """The run id every host of one plan shares (sha256 of the plan file), '' without a plan."""
    if settings.plan is None:
        return ""
    return hashlib.sha256(Path(settings.plan_path).read_bytes()).hexdigest()[:16]


def busy_error(domain, why):
    """The refusal of a domain in use, naming the lowest free one."""
    free = lowest_free_domain(exclude={domain})
    alt = f"the lowest free domain is {free} (--domain-id {free})" if free is not None else "no domain is free"
    return DomainBusyError(f"ROS_DOMAIN_ID {domain} is in use by {why}; {alt}; nothing started")


@contextlib.contextmanager
def hold_domain(settings):
    """This machine's lock on the run's domain, held for the ``with`` block (DomainBusyError if
    another arm holds it; two hosts of one plan in one network namespace are one run)."""
    rid = run_id(settings)
    host = settings.host.name if settings.plan is not None else None
    lock = DomainLock(settings.domain_id, {"out": str(settings.out.resolve()), "run_id": rid, "host": host})
    if not lock.try_acquire():
        h = lock.holder()
        if not (rid and h.get("run_id") == rid and h.get("host") != host):
            raise busy_error(settings.domain_id, f"another arm on this machine (spawner pid {h.get('pid', '?')}, "
                                                 f"run {h.get('out', '?')})")
    try:
        yield lock
    finally:
        lock.release()


def _nodes_started_here(settings) -> list:
    """The arm nodes this spawner starts (the probe counts only these on a host of a plan)."""
    h = settings.host
    out = [segment_node_fqn(i, settings.n) for i in h.segments]
    return (out + (["/arm/beam_simulator"] if h.simulator else [])
            + (["/arm/recorder"] if settings.records_here else []))


def _participants(settings) -> int:
    """Participant ids to list per peer address: the busiest host's processes plus spares."""
    plan = settings.plan
    return participants_for(max(plan.processes_on(h.name, settings.per_segment) for h in plan.hosts) + 1)


def probe_start(settings):
    """Start the graph probe with a throw-away DDS profile (nothing is written under --out)."""
    if settings.probe_timeout <= 0:
        return None
    plan, domain = settings.plan, settings.domain_id
    tmp = tempfile.TemporaryDirectory(prefix="softarm-probe-")
    if plan is not None and plan.security == "tls":
        env = strip_env(dict(os.environ, **client_files(plan, settings.host.name, Path(tmp.name), domain)))
    else:
        prof = write_profile(Path(tmp.name) / "fastdds.xml", domain, 16 if plan is None else _participants(settings),
                             **profile_kw(plan, settings.host, server_tools=True, lease_s=settings.lease))
        env = dict(os.environ, **client_env(prof, domain))
    env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
    proc = subprocess.Popen(probe_command(settings.probe_timeout, _nodes_started_here(settings) if plan else None),
                            env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, start_new_session=True, preexec_fn=child_setup)
    return proc, tmp


def probe_finish(probe, timeout: float) -> list:
    """The arm nodes the probe saw (empty if it saw none or could not run)."""
    if probe is None:
        return []
    proc, tmp = probe
    try:
        out, _ = proc.communicate(timeout=timeout + 15.0)
        if proc.returncode != 0:
            print(f"warning: the graph probe failed (status {proc.returncode}); other arms on the domain "
                  "were not looked for", file=sys.stderr, flush=True)
        found = json.loads(out.strip().splitlines()[-1]) if proc.returncode == 0 and out.strip() else []
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        proc.kill()
        proc.wait()
        found = []
    finally:
        tmp.cleanup()
    return found if isinstance(found, list) else []


def checked_gains(settings, spec) -> tuple:
    """The gains checked while the probe looks at the domain: ``(GainSet, gain digest)``.

    Raises the gain check's error, or DomainBusyError if the probe saw arm nodes not started here.
    """
    probe = probe_start(settings)
    try:
        gains = check_gains(settings, spec)
        digest = check_plan_gains(settings, gains)
    finally:
        found = probe_finish(probe, settings.probe_timeout)
    if found:
        raise busy_error(settings.domain_id, f"{len(found)} arm node(s) not started here ({', '.join(found[:3])}"
                                             f"{', ...' if len(found) > 3 else ''})")
    return gains, digest


def prepare_out(out: Path, overwrite: bool) -> None:
    """Make the run directory (its parents too); with ``overwrite``, what was there is removed first.

    Called only after every check has passed, so a refused start leaves the target as it was.
    """
    if out.exists() and overwrite and any(out.iterdir()):
        discard_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    write_marker(out, SPAWN_TOOL, [])
