"""The spawner's command line: its flags, their checks, a deployment plan folded in, and the
:class:`Settings` they make.

:func:`read_settings` parses ``scripts/spawn.py``'s flags, reads ``--plan`` (with ``--host``),
checks every value against the nodes' schema (``arm.node_params``) before anything starts or is
written, and returns one frozen :class:`Settings` with the model spec. Every error is a
:class:`common.errors.SoftArmError` naming the flag or the plan key (exit status 2). The graph,
the run loop and the summary read the Settings, never the argparse Namespace.
"""

from __future__ import annotations

import argparse
import dataclasses
import socket
import sys
import time
from pathlib import Path

from arm.node_params import SEGMENT_PARAMS, SIMULATOR_PARAMS, validate
from common.cli_errors import ArgumentParser
from common.errors import ParameterError, PlanError
from sim.model_args import add_model_arguments, add_plant_arguments, plant_from_args, spec_from_args
from sim.plant import check_plant_options
from spawner import ROOT
from spawner.flags import parse_foxglove
from spawner.plan import Host, Plan, check_host, read_plan
from spawner.tls import preflight, socket_buffer_warning
from soft_arm.domain import MAX_DOMAIN_ID

__all__ = ["Settings", "read_settings", "build_parser", "apply_plan", "validate_flags", "PROBE_S",
           "DEFAULT_FOXGLOVE"]

#: The first line of ``scripts/spawn.py --help``.
DESCRIPTION = "Spawn the node graph of the segmented arm: the beam simulator and N segment nodes."
PROBE_S = 2.0
DEFAULT_FOXGLOVE = "127.0.0.1:8765"


@dataclasses.dataclass(frozen=True)
class Settings:
    """One run of the spawner, as checked: the flags with a plan's values folded in.

    Times in seconds; ``None`` where a flag's absence means "the node's default".
    """

    n: int
    mode: str                      #: ``lockstep`` or ``realtime``
    layout: str                    #: ``process-per-segment`` or ``one-process``
    duration: float                #: sim time to run (0: until stopped)
    domain_id: int
    out: Path                      #: the run directory
    overwrite: bool
    gains: str | None              #: ``--gains`` (or the plan's); None: ``preflight.default_gains_dir``
    synthesize: bool
    skip_check: bool
    allow_unstable: bool
    plan: Plan | None              #: the deployment plan (``--plan``), None for a one-host run
    host: Host | None              #: this machine's host of the plan (``--host``)
    plan_path: str | None          #: ``--plan`` as given (summary.json names it so)
    probe_timeout: float
    command_timeout: float         #: the flag or the mode's default (:func:`_timeouts`)
    neighbour_timeout: float
    u_max: float
    w_max: float | None
    rt_priority: int | None
    lease: float | None
    kills: tuple                   #: ``--kill``: ((sim time, segment), ...) in flag order
    kick_at: tuple                 #: ``--kick-at`` sim times
    kick_segment: int
    kick_amplitude: float
    reconfigure: bool              #: not ``--no-reconfigure``
    recover_steps: int
    on_rogue: str
    executor: str
    use_sim_time: bool
    foxglove: str | None           #: ``[HOST:]PORT`` of the bridge (the flag or this host's in the plan)
    bag: bool                      #: not ``--no-bag``
    record: str                    #: ``--record``: aggregate (default) or all
    plot: bool                     #: not ``--no-plot``
    plant: dict                    #: the simulator's plant parameters (``SIMULATOR_PARAMS``)
    start_timeout: float
    wall_timeout: float
    respawn: bool
    quiet: bool
    progress: bool                 #: the live progress line (a terminal, not ``--quiet``)
    cli_daemon: bool               #: start the ``ros2`` daemon of the export lines (:func:`daemon_wanted`)
    actuator_period: float = 1e-4  #: ``--actuator-period``: real time, the actuators' sampling period, s

    @property
    def per_segment(self) -> bool:
        """One process per segment (the faithful layout)."""
        return self.layout == "process-per-segment"

    @property
    def records_here(self) -> bool:
        """This host runs the recorder (every one-host run; on a plan, its recorder host)."""
        return self.bag and (self.plan is None or self.plan.records_on(self.host.name))


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="spawn.py", description=DESCRIPTION,
                       epilog="exit status: 0 the run completed (a kill asked for with --kill is part of it); 1 "
                              "the run ended but something failed on its own (a segment that died unrequested, "
                              "the arm diverged, a node that did not stop cleanly); 2 bad input or a refused start")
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
    p.add_argument("--actuator-period", type=float, default=1e-4, metavar="H",
                   help="real time: the actuators' sampling period, s; a command takes over from the held one at "
                        "the first sample after its arrival (default 1e-4)")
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
    p.add_argument("--no-plot", action="store_true", help="do not write response.png")
    add_plant_arguments(p)
    p.add_argument("--kick-segment", type=int, default=0, help="segment of the kick service (default 0: the tip)")
    p.add_argument("--kick-amplitude", type=float, default=0.1,
                   help="kick service velocity step, m/s (default 0.1)")
    p.add_argument("--start-timeout", type=float, default=120.0,
                   help="wall time for the graph to come up, s (default 120)")
    p.add_argument("--wall-timeout", type=float, default=0.0, help="stop after this wall time, s (default 0: none)")
    p.add_argument("--skip-check", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--quiet", action="store_true", help="summary only")
    p.add_argument("--daemon", action=argparse.BooleanOptionalAction, default=None,
                   help="start the ros2 daemon of the printed export lines once the graph is complete (stopped "
                        "with the run), so that the first `ros2` listing from another shell answers at once "
                        "instead of waiting for discovery; default: on when someone watches the run "
                        "(--duration 0, or stdout is a terminal), off otherwise")
    return p


def daemon_wanted(flag: bool | None, duration: float, tty: bool) -> bool:
    """Whether the spawner starts the ``ros2`` daemon: ``--daemon`` / ``--no-daemon`` when given,
    else when the run is watched: until stopped (``--duration 0``) or on a terminal.

    A person who starts a run where they can see it and looks at it from a second shell should
    not wait out the discovery rules (docs/CLI.md); a run in a script or a test (stdout not a
    terminal) starts no extra DDS participant unless asked.
    """
    return bool(flag) if flag is not None else (duration == 0 or tty)


def read_settings(argv, *, tty: bool | None = None):
    """Parse and check ``scripts/spawn.py``'s command line ``argv`` (without the program name).

    ``tty``: stdout is a terminal (the live progress line); default ``sys.stdout.isatty()``.
    Returns ``(Settings, ModelSpec)``; raises a SoftArmError naming the bad flag or plan key.
    """
    argv = [str(a) for a in argv]
    args = build_parser().parse_args(argv)
    plan, host = apply_plan(args, argv)
    spec = spec_from_args(args)
    kills = validate_flags(args, spec)
    cmd_to, nb_to = _timeouts(args)
    tty = sys.stdout.isatty() if tty is None else tty
    return Settings(
        n=spec.n, mode=args.mode, layout=args.layout, duration=float(args.duration), domain_id=args.domain_id,
        out=Path(args.out) if args.out else ROOT / "runs" / time.strftime("%Y%m%d-%H%M%S"),
        overwrite=args.overwrite, gains=args.gains, synthesize=args.synthesize, skip_check=args.skip_check,
        allow_unstable=args.allow_unstable, plan=plan, host=host, plan_path=args.plan,
        probe_timeout=args.probe_timeout, command_timeout=cmd_to, neighbour_timeout=nb_to, u_max=args.u_max,
        w_max=args.w_max, rt_priority=args.rt_priority, lease=args.lease, kills=kills,
        kick_at=tuple(args.kick_at), kick_segment=args.kick_segment, kick_amplitude=args.kick_amplitude,
        reconfigure=not args.no_reconfigure, recover_steps=args.recover_steps, on_rogue=args.on_rogue,
        executor=args.executor, use_sim_time=args.use_sim_time, foxglove=args.foxglove, bag=not args.no_bag,
        record=args.record,
        plot=not args.no_plot, plant=_plant_params(args), start_timeout=args.start_timeout,
        wall_timeout=args.wall_timeout, respawn=args.respawn, quiet=args.quiet,
        progress=bool(not args.quiet and tty),
        cli_daemon=daemon_wanted(args.daemon, float(args.duration), tty),
        actuator_period=float(args.actuator_period)), spec


def _timeouts(args) -> tuple:
    """(command timeout, neighbour timeout), s: the flags or the mode's defaults."""
    lockstep = args.mode == "lockstep"
    # Lockstep timeouts are generous: on a loaded 2-core machine a neighbour was measured 0.2 s late
    # (which made a segment drop its terms for 72 steps of a demo run); a real death costs them once.
    # Real time: silence of S seconds (or an expired lease) is the only death; late is not dead
    # (docs/GRAPH.md, "Real time"): a segment stopped for 0.2 s is late, one killed is dead.
    cmd_to = args.command_timeout if args.command_timeout is not None else (2.0 if lockstep else 0.5)
    nb_to = args.neighbour_timeout if args.neighbour_timeout is not None else (1.0 if lockstep else 0.4)
    return cmd_to, nb_to


def _plant_params(args) -> dict:
    """The simulator's plant parameters (``arm.node_params.SIMULATOR_PARAMS``) from the plant flags."""
    kind, ic, amplitude, env, rod = plant_from_args(args)
    return {"plant": kind, "initial_condition": ic, "amplitude": 0.0 if amplitude is None else float(amplitude),
            "gravity": [float(v) for v in env.gravity], "fluid_density": env.fluid_density,
            "added_mass": env.added_mass, "drag": env.drag,
            "elements_per_segment": int(rod.get("elements_per_segment", 0)),
            "shear_modulus": float(rod.get("shear_modulus", 0.0))}


def validate_flags(args, spec) -> tuple:
    """Check every flag that becomes a node parameter against the nodes' schema (``arm.node_params``).

    Runs before anything is started or written; raises ParameterError naming the flag. Returns
    the ``--kill`` plan: ``((sim time, segment), ...)``.
    """
    if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        raise ParameterError("--domain-id", args.domain_id, f"must be in 0..{MAX_DOMAIN_ID}")
    cmd_to, nb_to = _timeouts(args)
    checks = [(SEGMENT_PARAMS, "u_max", "--u-max", args.u_max),
              (SEGMENT_PARAMS, "neighbour_timeout_s", "--neighbour-timeout", nb_to),
              (SIMULATOR_PARAMS, "command_timeout_s", "--command-timeout", cmd_to),
              (SIMULATOR_PARAMS, "duration", "--duration", args.duration),
              (SIMULATOR_PARAMS, "start_timeout_s", "--start-timeout", args.start_timeout),
              (SIMULATOR_PARAMS, "kick_segment", "--kick-segment", args.kick_segment),
              (SIMULATOR_PARAMS, "kick_amplitude", "--kick-amplitude", args.kick_amplitude),
              (SEGMENT_PARAMS, "recover_steps", "--recover-steps", args.recover_steps),
              (SEGMENT_PARAMS, "on_rogue", "--on-rogue", args.on_rogue),
              (SIMULATOR_PARAMS, "actuator_period_s", "--actuator-period", args.actuator_period)]
    if args.w_max is not None:
        checks.append((SIMULATOR_PARAMS, "w_max", "--w-max", args.w_max))
    kind, ic, amplitude, env, rod = plant_from_args(args)
    check_plant_options(kind, spec, ic, amplitude, env, rod)
    checks.extend((SIMULATOR_PARAMS, name, "--" + name.replace("_", "-"), value)
                  for name, value in _plant_params(args).items())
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
    kills = _kill_plan(args.kill, spec.n)
    if kills and args.layout != "process-per-segment":
        raise ParameterError("--kill", args.kill[0], "needs --layout process-per-segment (one process per segment)")
    for t in args.kick_at:
        if not (t >= 0 and t < 1e7):
            raise ParameterError("--kick-at", t, "must be a sim time >= 0 s")
    if not 0 <= args.probe_timeout <= 60:
        raise ParameterError("--probe-timeout", args.probe_timeout, "must be in [0, 60] s")
    if args.foxglove is not None:
        host, _ = parse_foxglove(args.foxglove)
        _check_bindable(host, args.foxglove)
    return kills


def _kill_plan(items, n: int) -> tuple:
    """``--kill SEG@T`` values -> ((T, SEG), ...), SEG in [1, n], T >= 0 s."""
    out = []
    for item in items:
        seg, sep, t = str(item).partition("@")
        try:
            seg_i, t_f = int(seg), float(t)
        except ValueError:
            raise ParameterError("--kill", item, "expected SEG@T, e.g. 9@1.0") from None
        if not sep or not 1 <= seg_i <= n or not (t_f >= 0 and t_f < 1e7):
            raise ParameterError("--kill", item, f"expected SEG@T with SEG in [1, {n}] and T >= 0 s")
        out.append((t_f, seg_i))
    return tuple(out)


def _check_bindable(host: str, text: str) -> None:
    """The bridge's address must be one of this machine's (checked by binding a free port on it), so
    that a wrong one is refused before anything starts."""
    try:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as sk:
            sk.bind((host, 0))
    except OSError as e:
        raise ParameterError("--foxglove", text, f"cannot listen on {host}: {e.strerror or e} (not an address of "
                                                 "this machine?)") from None


def _on_command_line(argv, flag: str) -> bool:
    """True if ``flag`` is on the command line (``--flag V`` or ``--flag=V``)."""
    return any(a == flag or a.startswith(flag + "=") for a in argv)


def apply_plan(args, argv) -> tuple:
    """Read ``--plan``, check ``--host`` and fold the plan into the flag values (PlanError: exit 2).

    The plan fixes N, the mode, the duration and the domain; flags may override the mode and the
    duration on the simulator host only, and must agree with the plan on every other host.
    Returns ``(plan, host)``, ``(None, None)`` without ``--plan``.
    """
    if args.plan is None:
        if args.host is not None:
            raise PlanError("--host", "needs --plan")
        args.mode = args.mode or "lockstep"
        args.duration = 20.0 if args.duration is None else args.duration
        return None, None
    if args.host is None:
        raise PlanError("--plan", "needs --host NAME (this machine's host in the plan)")
    plan = read_plan(args.plan)
    host = check_host(plan, args.host)
    if _on_command_line(argv, "--n") and args.n != plan.n:
        raise PlanError(f"{plan.path}: n", f"the plan says {plan.n}, --n says {args.n}")
    args.n = plan.n
    if _on_command_line(argv, "--domain-id") and args.domain_id != plan.domain_id:
        raise PlanError(f"{plan.path}: domain_id", f"the plan says {plan.domain_id}, --domain-id says {args.domain_id}")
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
    if not _on_command_line(argv, "--start-timeout"):
        args.start_timeout = plan.start_timeout
    if args.foxglove is None and host.foxglove is not None:
        args.foxglove = host.foxglove      # the bridge of the plan runs on this host
    if plan.security == "tls":
        preflight(plan, host.name)         # exit 2 naming the host: Fast DDS would fail silently
        note = socket_buffer_warning(host.name)
        if note:
            print(note, file=sys.stderr)
    return plan, host
