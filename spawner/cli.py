"""Spawn the node graph of the segmented arm: the beam simulator and N segment nodes.

    python scripts/spawn.py --n 40 --duration 20            # lockstep, shipped gains, domain 0
    python scripts/spawn.py --n 10 --gains DIR --mode realtime --duration 5 --out runs/rt

Steps: check the gains with ``python -m synthesis check`` (exit 2 on a bad set; with no gains
for N, exit 2 printing the synthesis command, or run it with ``--synthesize``); write a Fast DDS
loopback profile; start the simulator and the segments (one process per segment, or all in one
with ``--layout one-process``); wait for the run (``--duration`` sim seconds; the simulator ends
it); stop everything (SIGINT, then SIGTERM, then SIGKILL after a grace period; no orphans; own
Fast DDS /dev/shm leftovers removed); print the summary and write ``summary.json``, the PNG and
the rosbag2/MCAP bag (written by the simulator) under ``--out``.

Exit status: 0 success, 2 bad input (one line naming it), 1 the run ended but a node failed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from spawner import CONFIG, ROOT, child_pythonpath
from spawner.graph import Graph, timeouts
from spawner.summary import summarise
from spawner.supervise import ShmTracker, child_setup, stop_all
from spawner.flags import parse_foxglove
from spawner.plan import profile_kw
from sim.cli import add_model_arguments, spec_from_args
from common.errors import GainFileError, ParameterError, SoftArmError

__all__ = ["main", "run", "build_parser", "default_gains_dir", "synthesis_command", "validate_flags", "check_gains",
           "parse_foxglove"]

PROBE_S = 2.0
DEFAULT_FOXGLOVE = "127.0.0.1:8765"
#: The tool named in a run directory's output marker (``common.outputs``).
SPAWN_TOOL = "scripts/spawn.py"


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
    from sim.params import BeamParams
    base = BeamParams()
    for f in (f.name for f in dataclasses.fields(BeamParams)):
        if getattr(spec.params, f) != getattr(base, f):
            cmd += [f"--{f}", repr(getattr(spec.params, f))]
    return cmd


def build_parser() -> argparse.ArgumentParser:
    from common.cli import ArgumentParser
    p = ArgumentParser(prog="spawn.py", description=__doc__.split("\n\n")[0])
    add_model_arguments(p, n_default=40)
    p.add_argument("--gains", default=None, help="gain directory (default ros2_ws/src/soft_arm/config/gains_nN)")
    p.add_argument("--synthesize", action="store_true",
                   help="design the gains first if there are none for N (into out/gains_nN, outside the source "
                        "tree; later runs find them there)")
    p.add_argument("--duration", type=float, default=None, help="sim time to run, s (0: until stopped; default 20)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                   help="stepping mode (default lockstep: a step as soon as every segment answered); realtime "
                        "paces the simulator by the wall clock at the gains' control rate (control_rate_hz of "
                        "the gain files, set by python -m synthesis --rate; the shipped sets: 100 Hz) and warns "
                        "at the end when the run did not keep it")
    p.add_argument("--plan", default=None, help="deployment plan (YAML): which host runs what; with --host")
    p.add_argument("--host", default=None, help="this machine's host name in --plan")
    p.add_argument("--layout", choices=("process-per-segment", "one-process"), default="process-per-segment",
                   help="one process per segment (default, the faithful layout) or all segments in one process")
    p.add_argument("--out", default=None, help="run directory (default runs/<time>): new or empty; a directory "
                   "holding anything (an earlier run included) is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true", help="replace --out whatever it holds")
    p.add_argument("--allow-unstable", action="store_true",
                   help="run a gain set whose loop is unstable at its rate (the divergence bound --w-max stops it)")
    p.add_argument("--w-max", type=float, default=None,
                   help="divergence bound: the simulator stops the run when any |w_i| exceeds it, m (default 10)")
    p.add_argument("--probe-timeout", type=float, default=PROBE_S,
                   help=f"how long to look for other arm nodes on the domain before starting, s "
                        f"(default {PROBE_S:g}; 0: skip)")
    p.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID of the graph (default 0)")
    p.add_argument("--respawn", action="store_true",
                   help="restart a segment process that dies unrequested (the run still exits 1)")
    p.add_argument("--u-max", type=float, default=float("inf"), help="actuator limit |u_i|, m/s^2 (default none)")
    p.add_argument("--command-timeout", type=float, default=None,
                   help="lockstep: simulator's wait for a command; realtime: silence after which a segment is "
                        "declared dead, s (default 2.0 lockstep, 0.5 realtime)")
    p.add_argument("--neighbour-timeout", type=float, default=None,
                   help="lockstep: segment's wait for a neighbour; realtime: silence after which a neighbour is "
                        "lost, s (default 1.0 lockstep, 0.4 realtime; "
                        "must be shorter than --command-timeout)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="P",
                   help="run the simulator and the segments SCHED_FIFO at priority P (1-99), the recorder and the "
                        "spawner at nice +10 (real time; needs root or CAP_SYS_NICE: otherwise one warning line)")
    p.add_argument("--lease", type=float, default=None,
                   help="DDS participant liveliness lease, s: a peer not heard from for that long is gone (real time: "
                        "a dead segment or a lost neighbour); default 3")
    p.add_argument("--kill", action="append", default=[], metavar="SEG@T",
                   help="fault injection: SIGKILL segment SEG's process when sim time reaches T s (repeatable)")
    p.add_argument("--kick-at", action="append", type=float, default=[], metavar="T",
                   help="call the simulator's kick service when sim time reaches T s (repeatable)")
    p.add_argument("--no-reconfigure", action="store_true",
                   help="segments drop a lost neighbour's terms instead of switching to their fallback rows")
    p.add_argument("--recover-steps", type=int, default=3,
                   help="on-time steps of a lost neighbour before a segment returns to its nominal row (default 3)")
    p.add_argument("--on-rogue", choices=("fault", "log"), default="fault",
                   help="a stranger's publisher on a sensor, state or command topic (not in the roster, on the "
                        "graph > 2 s): fault acts (its command topic ignored: u = 0; a state topic: that neighbour "
                        "lost; a sensor topic: that segment stops commanding), log only logs (default fault)")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="rclpy executor of every node: events (rclpy.experimental.EventsExecutor, default) or "
                        "single (SingleThreadedExecutor)")
    p.add_argument("--use-sim-time", action="store_true",
                   help="segment nodes follow /clock (costs one more delivery per segment per step; their "
                        "logic uses the message stamps either way)")
    p.add_argument("--foxglove", nargs="?", const=DEFAULT_FOXGLOVE, default=None, metavar="[HOST:]PORT",
                   help=f"also start the Foxglove bridge: a WebSocket server for the Foxglove app (bare flag: "
                        f"{DEFAULT_FOXGLOVE}; port 0 takes a free port and prints it; loopback unless HOST says "
                        "otherwise, and its services are open to any client that reaches the port)")
    p.add_argument("--no-bag", action="store_true", help="do not record the bag")
    p.add_argument("--record", choices=("aggregate", "all"), default="aggregate",
                   help="what the bag holds: aggregate (default: /arm/joint_states, the whole arm every step, and "
                        "the run's few topics) or all (also every segment's sensor, state and command; the "
                        "recorder then runs at nice +10, below the loop)")
    # Benchmark only: the simulator writes the bag itself (the layout before the recorder node).
    p.add_argument("--bag-in-simulator", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--no-plot", action="store_true", help="do not write response.png")
    from sim.cli import add_plant_arguments
    add_plant_arguments(p)
    p.add_argument("--kick-segment", type=int, default=0, help="segment of the kick service (default 0: the tip)")
    p.add_argument("--kick-amplitude", type=float, default=0.1,
                   help="kick service velocity step, m/s (default 0.1)")
    p.add_argument("--start-timeout", type=float, default=120.0,
                   help="wall time for the graph to come up, s (default 120)")
    p.add_argument("--wall-timeout", type=float, default=0.0, help="stop after this wall time, s (default 0: none)")
    p.add_argument("--skip-check", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--quiet", action="store_true", help="summary only")
    return p


def validate_flags(args, spec) -> None:
    """Check every flag that becomes a node parameter against the nodes' schema (``arm.node_params``).

    Runs before anything is started or written; raises ParameterError naming the flag.
    """
    from arm.node_params import SEGMENT_PARAMS, SIMULATOR_PARAMS, validate
    from soft_arm.domain import MAX_DOMAIN_ID
    if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        raise ParameterError("--domain-id", args.domain_id, f"must be in 0..{MAX_DOMAIN_ID}")
    cmd_to, nb_to = timeouts(args)
    checks = [(SEGMENT_PARAMS, "u_max", "--u-max", args.u_max),
              (SEGMENT_PARAMS, "neighbour_timeout_s", "--neighbour-timeout", nb_to),
              (SIMULATOR_PARAMS, "command_timeout_s", "--command-timeout", cmd_to),
              (SIMULATOR_PARAMS, "duration", "--duration", args.duration),
              (SIMULATOR_PARAMS, "start_timeout_s", "--start-timeout", args.start_timeout),
              (SIMULATOR_PARAMS, "kick_segment", "--kick-segment", args.kick_segment),
              (SIMULATOR_PARAMS, "kick_amplitude", "--kick-amplitude", args.kick_amplitude),
              (SEGMENT_PARAMS, "recover_steps", "--recover-steps", args.recover_steps),
              (SEGMENT_PARAMS, "on_rogue", "--on-rogue", args.on_rogue)]
    if args.w_max is not None:
        checks.append((SIMULATOR_PARAMS, "w_max", "--w-max", args.w_max))
    from sim.cli import plant_from_args
    from sim.plant import check_plant_options
    from spawner.graph import plant_params
    kind, ic, amplitude, env, rod = plant_from_args(args)
    check_plant_options(kind, spec, ic, amplitude, env, rod)
    checks.extend((SIMULATOR_PARAMS, name, "--" + name.replace("_", "-"), value)
                  for name, value in plant_params(args).items())
    for schema, name, flag, value in checks:
        try:
            validate(schema, name, value)
        except ParameterError as e:
            raise ParameterError(flag, value, e.reason) from None
    if not nb_to < cmd_to:
        raise ParameterError("--neighbour-timeout", nb_to, f"must be shorter than --command-timeout ({cmd_to})")
    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        raise ParameterError("--rt-priority", args.rt_priority, "must be in [1, 99]")
    if args.lease is not None and not 0.1 <= args.lease <= 3600:
        raise ParameterError("--lease", args.lease, "must be in [0.1, 3600] s")
    if args.kick_segment > spec.n:
        raise ParameterError("--kick-segment", args.kick_segment, f"must be in [0, {spec.n}] (0: the tip)")
    if not (args.wall_timeout >= 0 and args.wall_timeout < 1e7):
        raise ParameterError("--wall-timeout", args.wall_timeout, "must be >= 0 s")
    args.kill_plan = []
    for item in args.kill:
        seg, sep, t = str(item).partition("@")
        try:
            seg_i, t_f = int(seg), float(t)
        except ValueError:
            raise ParameterError("--kill", item, "expected SEG@T, e.g. 9@1.0") from None
        if not sep or not 1 <= seg_i <= spec.n or not (t_f >= 0 and t_f < 1e7):
            raise ParameterError("--kill", item, f"expected SEG@T with SEG in [1, {spec.n}] and T >= 0 s")
        args.kill_plan.append((t_f, seg_i))
    if args.kill_plan and args.layout != "process-per-segment":
        raise ParameterError("--kill", args.kill[0], "needs --layout process-per-segment (one process per segment)")
    for t in args.kick_at:
        if not (t >= 0 and t < 1e7):
            raise ParameterError("--kick-at", t, "must be a sim time >= 0 s")
    if not 0 <= args.probe_timeout <= 60:
        raise ParameterError("--probe-timeout", args.probe_timeout, "must be in [0, 60] s")
    if args.foxglove is not None:
        host, _ = parse_foxglove(args.foxglove)
        _check_bindable(host, args.foxglove)


def _check_bindable(host: str, text: str) -> None:
    """The bridge's address must be one of this machine's (checked by binding a free port on it), so
    that a wrong one is refused before anything starts."""
    import socket
    try:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as sk:
            sk.bind((host, 0))
    except OSError as e:
        raise ParameterError("--foxglove", text, f"cannot listen on {host}: {e.strerror or e} (not an address of "
                                                 "this machine?)") from None




def check_gains(args, spec):
    """Run the synthesis check verb on the gain directory; returns the GainSet (exit-2 errors raised)."""
    from synthesis.gains import read_gain_dir
    path = Path(args.gains) if args.gains else default_gains_dir(spec.n)
    if not path.is_dir():
        cmd = synthesis_command(spec, path)
        if not args.synthesize:
            raise GainFileError(path, "", "no gain directory for this N; make it with: "
                                + " ".join(shlex.quote(c) for c in cmd) + "  (or pass --synthesize)")
        path.parent.mkdir(parents=True, exist_ok=True)
        print(f"synthesising gains: {' '.join(shlex.quote(c) for c in cmd)}", flush=True)
        r = subprocess.run(cmd)
        if r.returncode != 0:
            raise GainFileError(path, "", f"synthesis failed with exit status {r.returncode}")
    if not args.skip_check:
        cmd = [sys.executable, "-m", "synthesis", "check", str(path), "--n", str(spec.n), "--bc", spec.bc]
        r = subprocess.run(cmd + (["--allow-unstable"] if args.allow_unstable else []), capture_output=True,
                           text=True, env=dict(os.environ, PYTHONPATH=os.pathsep.join(
                               [str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))))
        if r.returncode != 0:
            line = (r.stderr.strip().splitlines() or [f"exit status {r.returncode}"])[-1]
            raise GainFileError(path, "", f"synthesis check failed: {line.removeprefix('error: ')}")
        if not args.quiet:
            print(f"gains: {r.stdout.strip()}", flush=True)
        for line in r.stderr.strip().splitlines():
            if line.startswith("warning:"):
                print(f"gains: {line}", file=sys.stderr, flush=True)
    gs = read_gain_dir(path, n=spec.n, model_hash=spec.hash)
    if args.skip_check and not args.allow_unstable:
        # The quick path (tests) skips the full certificate, never the stability test.
        from synthesis.sampled import spectral_radius_zoh
        rho = spectral_radius_zoh(spec, gs.K, 1.0 / gs.rate_hz)
        if rho >= 1.0:
            raise GainFileError(path, "", f"the closed loop is unstable at {gs.rate_hz:g} Hz (spectral radius "
                                          f"{rho:.6f}); refused (--allow-unstable runs it)")
    gs = read_gain_dir(path, n=spec.n, model_hash=spec.hash)
    return gs


def prepare_out(out: Path, overwrite: bool) -> None:
    """Make the run directory (its parents too); with ``overwrite``, what was there is removed first.

    Called only after every check has passed, so a refused start leaves the target as it was.
    """
    import shutil
    import tempfile
    if out.exists() and overwrite and any(out.iterdir()):
        old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".old"))
        os.replace(out, old / "d")
        shutil.rmtree(old, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    from common.outputs import write_marker
    write_marker(out, SPAWN_TOOL, [])


def _run_id(args) -> str:
    """The run id every host of one plan shares (sha256 of the plan file), '' without a plan."""
    if args.plan_obj is None:
        return ""
    import hashlib
    return hashlib.sha256(Path(args.plan).read_bytes()).hexdigest()[:16]


def check_plan_gains(args, gains) -> None:
    """The gain digest (sha256 of K.npz) against the plan's, and the rate; sets ``args.gain_digest``."""
    from spawner.plan import gain_digest
    args.gain_digest = gain_digest(gains.path)
    plan = args.plan_obj
    if plan is None:
        return
    if plan.gain_digest and plan.gain_digest != args.gain_digest:
        raise GainFileError(gains.path / "K.npz", "", f"digest {args.gain_digest} differs from the plan's "
                            f"gain_digest {plan.gain_digest}")
    if plan.rate is not None and abs(plan.rate - gains.rate_hz) > 1e-9 * plan.rate:
        raise GainFileError(gains.path, "control_rate_hz", f"{gains.rate_hz:g} Hz differs from the plan's rate "
                            f"{plan.rate:g} Hz")


def host_profile_kw(args, server_tools: bool = False) -> dict:
    """Keyword arguments of ``soft_arm.dds.profile_xml`` for this host (empty without a plan)."""
    return profile_kw(args.plan_obj, args.host_obj, server_tools, lease_s=getattr(args, "lease", None))


def _mine(args) -> list:
    """The arm nodes this spawner starts (the probe counts only these on a host of a plan)."""
    from arm.names import segment_node_fqn
    h = args.host_obj
    out = [segment_node_fqn(i, args.n) for i in h.segments]
    rec = h.recorder or (h.simulator and not any(x.recorder for x in args.plan_obj.hosts))
    return (out + (["/arm/beam_simulator"] if h.simulator else [])
            + (["/arm/recorder"] if rec and not args.no_bag else []))


def _probe_start(args):
    """Start the graph probe with a throw-away DDS profile (nothing is written under --out)."""
    import tempfile
    from soft_arm.dds import client_env, write_profile
    from soft_arm.domain import probe_command
    if args.probe_timeout <= 0:
        return None
    tmp = tempfile.TemporaryDirectory(prefix="softarm-probe-")
    if args.plan_obj is not None and args.plan_obj.security == "tls":
        from spawner.tls import client_files, strip_env
        env = strip_env(dict(os.environ, **client_files(args.plan_obj, args.host, Path(tmp.name), args.domain_id)))
    else:
        prof = write_profile(Path(tmp.name) / "fastdds.xml", args.domain_id, 16 if args.plan_obj is None else
                             _participants(args), **host_profile_kw(args, server_tools=True))
        env = dict(os.environ, **client_env(prof, args.domain_id))
    env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
    proc = subprocess.Popen(probe_command(args.probe_timeout, _mine(args) if args.plan_obj else None), env=env,
                            stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, start_new_session=True, preexec_fn=child_setup)
    return proc, tmp


def _probe_finish(probe, timeout: float) -> list:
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


def _participants(args) -> int:
    """Participant ids to list per peer address: the busiest host's processes plus spares."""
    from soft_arm.dds import participants_for
    per = args.layout == "process-per-segment"
    return participants_for(max(args.plan_obj.processes_on(h.name, per) for h in args.plan_obj.hosts) + 1)


def _busy(domain, why):
    from soft_arm.domain import DomainBusyError, lowest_free_domain
    free = lowest_free_domain(exclude={domain})
    alt = f"the lowest free domain is {free} (--domain-id {free})" if free is not None else "no domain is free"
    return DomainBusyError(f"ROS_DOMAIN_ID {domain} is in use by {why}; {alt}; nothing started")


def _given(argv, flag: str) -> bool:
    """True if ``flag`` is on the command line (``--flag V`` or ``--flag=V``)."""
    return any(a == flag or a.startswith(flag + "=") for a in argv)


def apply_plan(args, argv) -> None:
    """Read ``--plan``, check ``--host`` and fold the plan into ``args`` (PlanError: exit 2).

    The plan fixes N, the mode, the duration and the domain; flags may override the mode and the
    duration on the simulator host only, and must agree with the plan on every other host.
    """
    from common.errors import PlanError
    from spawner.plan import check_host, read_plan
    args.plan_obj = None
    args.host_obj = None
    if args.plan is None:
        if args.host is not None:
            raise PlanError("--host", "needs --plan")
        args.mode = args.mode or "lockstep"
        args.duration = 20.0 if args.duration is None else args.duration
        return
    if args.host is None:
        raise PlanError("--plan", "needs --host NAME (this machine's host in the plan)")
    plan = read_plan(args.plan)
    host = check_host(plan, args.host)
    args.plan_obj, args.host_obj = plan, host
    if _given(argv, "--n") and args.n != plan.n:
        raise PlanError(f"{plan.path}: n", f"the plan says {plan.n}, --n says {args.n}")
    args.n = plan.n
    for flag, key in (("--domain-id", "domain_id"),):
        if _given(argv, flag) and getattr(args, key) != getattr(plan, key):
            raise PlanError(f"{plan.path}: {key}",
                            f"the plan says {getattr(plan, key)}, {flag} says {getattr(args, key)}")
    args.domain_id = plan.domain_id
    for flag, key in (("--mode", "mode"), ("--duration", "duration")):
        v = getattr(args, key)
        if v is not None and v != getattr(plan, key) and not host.simulator:
            raise PlanError(f"{plan.path}: {key}", f"the plan says {getattr(plan, key)}, {flag} says {v} (flags may "
                            f"override the plan on the simulator host {plan.simulator_host.name} only)")
        if v is None:
            setattr(args, key, getattr(plan, key))
    if args.gains is None and plan.gains is not None:
        args.gains = str((Path(plan.path).parent / plan.gains)) if not Path(plan.gains).is_absolute() else plan.gains
    if not _given(argv, "--start-timeout"):
        args.start_timeout = plan.start_timeout
    if args.foxglove is None and host.foxglove is not None:
        args.foxglove = host.foxglove      # the bridge of the plan runs on this host
    if plan.security == "tls":
        from spawner.tls import preflight
        preflight(plan, host.name)         # exit 2 naming the host: Fast DDS would fail silently


def run(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    apply_plan(args, argv)
    spec = spec_from_args(args)
    validate_flags(args, spec)
    # A live progress line on a terminal only: nothing extra when stdout is not a TTY or with
    # --quiet, so the lines tools read stay as they are.
    args.progress = bool(not args.quiet and sys.stdout.isatty())
    progress = Progress() if args.progress else None
    def say(*a, **k):
        if args.quiet:
            return
        if progress is not None:
            progress.clear()
        print(*a, **k, flush=True)
    args.progress_line = progress
    out = Path(args.out) if args.out else ROOT / "runs" / time.strftime("%Y%m%d-%H%M%S")
    from common.outputs import check_dir_target
    check_dir_target(out, SPAWN_TOOL, overwrite=args.overwrite, replaceable=False)
    from soft_arm.domain import DomainLock
    run_id = _run_id(args)
    lock = DomainLock(args.domain_id, {"out": str(out.resolve()), "run_id": run_id,
                                       "host": args.host if args.plan_obj else None})
    if not lock.try_acquire():
        h = lock.holder()
        # Two hosts of one plan in one network namespace are one run, not two arms.
        if not (run_id and h.get("run_id") == run_id and h.get("host") != args.host):
            raise _busy(args.domain_id, f"another arm on this machine (spawner pid {h.get('pid', '?')}, "
                                        f"run {h.get('out', '?')})")
    try:
        probe = _probe_start(args)
        try:
            gains = check_gains(args, spec)
            check_plan_gains(args, gains)
        finally:
            found = _probe_finish(probe, args.probe_timeout)
        if found:
            raise _busy(args.domain_id, f"{len(found)} arm node(s) not started here ({', '.join(found[:3])}"
                                        f"{', ...' if len(found) > 3 else ''})")
        return _run_graph(args, spec, gains, out, say)
    finally:
        lock.release()


#: Segment node exit statuses that end a run on purpose (``soft_arm.segment_node``).
RUN_FINISHED, RUN_ABORTED, HOST_LOST = 0, 4, 5
SHM_LOOK_S = 0.25        # s between two looks at a child's /dev/shm files once the graph runs


def _run_graph(args, spec, gains, out: Path, say) -> int:
    prepare_out(out, args.overwrite)
    shm = ShmTracker()
    g = Graph(args, spec, gains, out, log=say)
    where = f", host {args.host} ({args.host_obj.address}) of plan {args.plan}" if args.plan_obj else ""
    say(f"# graph of {spec.n} segments, {args.mode}, {args.layout}, domain {args.domain_id}{where}; to look at it "
        f"from another shell:\n{g.export_lines()}")
    stop = {"sig": None}

    def on_signal(sig, frame):
        stop["sig"] = sig
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.time()
    status = 0
    failed = []
    injected = []
    respawned = []           # segments restarted after an unrequested death (--respawn)
    run_ends = {}            # segment process -> (status, line) of a run that ended for it
    watch = None
    cli_daemon = None
    try:
        if args.rt_priority is not None:
            from spawner.supervise import check_rt_priority
            why = check_rt_priority(args.rt_priority)
            if why:
                print(f"warning: --rt-priority {args.rt_priority}: {why}; running at normal priority",
                      file=sys.stderr, flush=True)
            else:
                for p in ([g.sim] if g.sim is not None else []) + g.segments:
                    p.sched = ("fifo", args.rt_priority)
                if g.recorder is not None:
                    g.recorder.sched = ("nice", 10)
                os.nice(10)          # the spawner too: below the loop
        if g.discovery_server is not None:
            g.discovery_server.start()
            time.sleep(0.3)          # its port open before the first client looks for it
        if g.recorder is not None:
            g.recorder.start()       # first: the simulator and the segments wait for its readers
        if g.bridge is not None:
            g.bridge.start()
        if g.sim is not None:
            g.sim.start()
        for p in g.segments:
            p.start()
        watch = g.start_clock_watch()     # before the run starts, so it sees /clock from step 0
        from spawner.tls import start_listen_check
        start_listen_check(g, failed, say)
        g.write_state("starting")
        t_running = None
        bridge_url = None
        shm_next = []            # pids still to look at in this round (after the graph is complete)
        shm_watched = 0.0
        while stop["sig"] is None:
            time.sleep(0.05)
            # Which /dev/shm files are ours: what our processes map (the directory is shared).
            # Every child is looked at once a second until the graph is complete; then, as one
            # look costs the loop ~1 ms, one child every 0.25 s in turn (a participant made late,
            # e.g. a respawn, is still seen), and every child before a deliberate kill and at the stop.
            now_m = time.monotonic()
            if t_running is None and now_m - shm_watched >= 1.0:
                shm_watched = now_m
                shm.watch(_pids(g, watch))
            elif t_running is not None and now_m - shm_watched >= SHM_LOOK_S:
                shm_watched = now_m
                if not shm_next:
                    shm_next = _pids(g, watch)
                if shm_next:
                    shm.watch([shm_next.pop()])
            if g.bridge is not None and bridge_url is None and g.bridge_url() is not None:
                bridge_url = g.bridge_url()
                say(f"foxglove: {bridge_url} (subprotocol foxglove.sdk.v1)")
            if g.bridge is not None and g.bridge.popen is not None and not g.bridge.signalled:
                rc = g.bridge.poll()
                if rc is not None:
                    g.bridge.failures.append(rc)
                    if rc == 2 and t_running is None:      # reported once, as the error line at the end
                        failed.append(f"foxglove_bridge refused to start: {g.bridge.log_tail(1)}")
                        stop["sig"] = "refused"
                        break
                    say(f"foxglove_bridge exited with status {rc}: {g.bridge.log_tail(1)}")
                    g.bridge.popen = None
            if args.progress_line is not None and t_running is not None:
                args.progress_line.show(out / "progress.json")
            if t_running is None and g.sim is not None and (out / "started.json").exists():
                t_running = time.time()
                g.write_state("running")
                say(f"graph complete after {t_running - t0:.1f} s: running")
                if args.duration == 0:
                    cli_daemon = _cli_daemon(g, "start")
            if watch is not None:
                for t_at, t_sim in watch.new_instants():
                    for seg in [sg for tk, sg in args.kill_plan if tk == t_at]:
                        p = g.segment_proc(seg)
                        if p is not None and p.poll() is None:
                            shm.watch([p.pid])       # its shared-memory files, before they are orphaned
                            p.injected = True
                            os.killpg(p.pid, signal.SIGKILL)
                            injected.append({"segment": seg, "planned_s": t_at, "sim_time_s": t_sim})
                            say(f"{p.name} killed at sim time {t_sim:.2f} s (--kill {seg}@{t_at:g})")
            rc = g.sim.poll() if g.sim is not None else None
            if rc is not None:
                if rc != 0:
                    run_status = _sim_status(out)
                    failed.append(f"beam_simulator: {run_status}" if run_status and run_status.startswith("diverged")
                                  else f"beam_simulator exited with status {rc}: {g.sim.log_tail(3)}")
                break
            ds = g.discovery_server
            if ds is not None and ds.poll() is not None and not ds.signalled:
                failed.append(f"fast-discovery-server exited with status {g.discovery_server.poll()}: "
                              f"{g.discovery_server.log_tail(1)}")
                g.discovery_server.popen = None
            for p in g.segments:
                rc = p.poll()
                if rc is None or p.signalled or p in run_ends:
                    continue
                if getattr(p, "injected", False):
                    p.popen = None           # killed on purpose: not a failure
                    continue
                if rc in (RUN_FINISHED, RUN_ABORTED, HOST_LOST):
                    # The run ended for this process (finished, aborted, or its simulator host lost).
                    run_ends[p] = (rc, p.log_tail(1).split("]: ")[-1].strip())
                    continue
                p.failures.append(rc)
                if t_running is None and rc == 2:
                    failed.append(f"{p.name} refused to start: {p.log_tail(1)}")
                    stop["sig"] = "refused"
                    break
                if args.respawn:
                    say(f"{p.name} exited with status {rc}: respawning")
                    if args.layout == "process-per-segment":
                        respawned.append(g.my_segments[g.segments.index(p)])
                    p.start()
                    g.write_state("running" if t_running else "starting")
                else:
                    say(f"{p.name} exited with status {rc}")
                    p.popen = None
            if g.recorder is not None and g.recorder.poll() is not None and g.recorder not in run_ends:
                rc = g.recorder.poll()
                if rc in (RUN_FINISHED, RUN_ABORTED, HOST_LOST):
                    run_ends[g.recorder] = (rc, g.recorder.log_tail(2).splitlines()[0].split("]: ")[-1].strip())
                elif not g.recorder.signalled:
                    failed.append(f"recorder exited with status {rc}: {g.recorder.log_tail(1)}")
                    g.recorder.popen = None
            ended = [p for p in g.segments + ([g.recorder] if g.recorder is not None else [])]
            if g.sim is None and ended and all(p.poll() is not None or p.popen is None for p in ended):
                break                        # a host without the simulator: every process has ended
            if args.wall_timeout and time.time() - t0 > args.wall_timeout:
                say(f"wall timeout of {args.wall_timeout} s: stopping")
                break
    finally:
        shm.watch(_pids(g, watch))
        if g.recorder is not None and g.recorder.poll() is None and g.sim is not None and g.sim.poll() is not None:
            # The recorder closes the bag by itself once the run state says the run has ended.
            t_rec = time.monotonic() + 15.0
            while g.recorder.poll() is None and time.monotonic() < t_rec:
                time.sleep(0.05)
        # The recorder stops last, so that it takes what the others sent up to their end.
        hung = stop_all([p for p in g.procs if p is not g.discovery_server and p is not g.recorder]
                        + ([watch.proc] if watch is not None else []), log=say)
        if g.recorder is not None:
            hung += stop_all([g.recorder], log=say)
        if g.discovery_server is not None:
            hung += stop_all([g.discovery_server], log=say)
        removed = shm.clean()
        g.write_state("stopped")
        if cli_daemon is not None:
            _cli_daemon(g, "stop", wait=True)
    # The stop handlers stay until the summary is written: a Ctrl-C that comes while the graph
    # is already stopping must not kill the spawner before summary.json exists.
    try:
        return _finish(args, spec, gains, out, g, stop, say, t0=t0, hung=hung, removed=removed, failed=failed,
                       status=status, injected=injected, run_ends=run_ends, respawned=respawned)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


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


def _cli_daemon(g, verb: str, wait: bool = False):
    """``ros2 daemon start|stop`` in the environment of the printed export lines.

    A run until Ctrl-C (``--duration 0``) is there to be looked at: its daemon is started as soon
    as the graph is complete, so that it has discovered the graph by the time a second shell asks
    (a fresh ``ros2`` process must wait for discovery to settle, 3.5 s at least, docs/CLI.md); it
    is stopped with the run.
    """
    env = dict(os.environ, **g.tools_env)
    env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
    p = subprocess.Popen([sys.executable, "-m", "ros2lite", "daemon", verb], cwd=ROOT, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    if wait:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
    return p


def _pids(g, watch) -> list:
    """The processes of this host that are running now."""
    procs = g.procs + ([watch.proc] if watch is not None else [])
    return [p.pid for p in procs if p.popen is not None and p.poll() is None]


def _finish(args, spec, gains, out, g, stop, say, *, t0, hung, removed, failed, status, injected,
            run_ends, respawned=()) -> int:
    """After the stop: collect the failures, summarise the run, return the exit status."""
    if getattr(args, "progress_line", None) is not None:
        args.progress_line.clear()
    for p in g.segments:
        if p.failures:
            failed.append(f"{p.name} died {len(p.failures)} time(s) (exit status {p.failures})")
    if g.bridge is not None and g.bridge.failures and not any(f.startswith("foxglove_bridge") for f in failed):
        failed.append(f"foxglove_bridge exited with status {g.bridge.failures[0]} during the run (see its log)")
    if (g.sim is not None and g.sim.popen and g.sim.popen.returncode not in (0, None)
            and g.sim.popen.returncode != -signal.SIGINT):
        if not any(f.startswith("beam_simulator") for f in failed):
            failed.append(f"beam_simulator ended with status {g.sim.popen.returncode}")
    for p in g.procs:
        if p.popen and p.popen.returncode not in (0, None) and not p.failures and p is not g.sim and p not in run_ends:
            failed.append(f"{p.name} ended with status {p.popen.returncode} at stop")
    from common.atomic import write_json_atomic
    from common.outputs import write_marker
    if stop["sig"] == "refused":
        write_json_atomic(out / "summary.json", {"status": "refused", "reason": failed[0] if failed else "",
                                                 "failed": failed, "n": spec.n})
        write_marker(out, SPAWN_TOOL)
        for f in failed:
            print(f"error: {f}", file=sys.stderr)
        return 2
    lost = sorted({line for rc, line in run_ends.values() if rc == HOST_LOST})
    aborted = sorted({line for rc, line in run_ends.values() if rc == RUN_ABORTED})
    if g.sim is None:
        # A segments host: its result is how the run ended for its processes.
        if lost:
            print("error: simulator host lost", file=sys.stderr, flush=True)
            status = 1
        elif aborted:
            print(f"error: {aborted[0]}", file=sys.stderr, flush=True)
            status = 1
        elif stop["sig"] is None and not failed and run_ends:
            say(f"host {args.host}: {next(iter(run_ends.values()))[1]}")
        if failed:
            status = 1
        for f in failed:
            print(f"error: {f}", file=sys.stderr)
        _host_summary(args, out, g, t0, run_ends, failed, hung, removed, status)
        write_marker(out, SPAWN_TOOL)
        return status
    summary = None
    if (out / "run.npz").exists():
        summary = summarise(out, spec, gains, args, t_spawn=t0, hung=hung, shm_removed=removed, failed=failed,
                            plot=not args.no_plot, injected=injected, respawned=respawned)
        print(summary["text"], flush=True)
    else:
        reason = "the simulator wrote no run.npz (see logs)"
        write_json_atomic(out / "summary.json", {"status": "failed", "reason": failed[0] if failed else reason,
                                                 "failed": failed, "n": spec.n})
        print(f"error: {reason}", file=sys.stderr)
        status = 1
    for f in failed:
        print(f"error: {f}", file=sys.stderr)
    if failed:
        status = 1
    if args.plan_obj is not None:
        _host_summary(args, out, g, t0, run_ends, failed, hung, removed, status)
    write_marker(out, SPAWN_TOOL)
    if stop["sig"] in (signal.SIGINT, signal.SIGTERM):
        say(f"stopped by signal {stop['sig']}")
    return status


def _host_summary(args, out: Path, g, t0, run_ends, failed, hung, removed, status) -> None:
    """``host_summary.json``: what this host of a plan ran and how it ended."""
    from common.atomic import write_json_atomic
    h = args.host_obj
    write_json_atomic(out / "host_summary.json", {
        "host": h.name, "address": h.address, "plan": str(args.plan), "run_id": _run_id(args),
        "simulator": h.simulator, "recorder": h.recorder, "segments": list(h.segments), "status": status,
        "run_end": sorted({line for _, line in run_ends.values()}), "failed": list(failed),
        "exit_statuses": {p.name: (p.popen.returncode if p.popen else None) for p in g.procs},
        "wall_time_s": time.time() - t0, "hung_at_stop": list(hung), "shm_files_removed": len(removed),
        "gain_digest": getattr(args, "gain_digest", ""), "discovery": args.plan_obj.discovery.mode,
        "security": args.plan_obj.security})


def _sim_status(out: Path):
    """The simulator's own account of the run (``run_status`` of simulator.json), or None."""
    try:
        return json.loads((out / "simulator.json").read_text()).get("run_status")
    except (OSError, ValueError, AttributeError):
        return None


class _PipeSafe:
    """stdout that survives its reader going away (``spawn.py ... | head``): after a broken pipe the
    rest of the output is dropped, and the run goes on to its summary.json and its normal stop."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._drop()
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._drop()

    def _drop(self):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, self._stream.fileno())     # the interpreter's own flush at exit must not fail
        os.close(devnull)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def main(argv=None) -> int:
    if not isinstance(sys.stdout, _PipeSafe):
        sys.stdout = _PipeSafe(sys.stdout)
    try:
        return run(argv)
    except SoftArmError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
