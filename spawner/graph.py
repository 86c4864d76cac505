"""The processes of one arm and their environment."""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import sys
from pathlib import Path

from spawner import child_pythonpath
from spawner.supervise import Proc

__all__ = ["Graph", "timeouts", "ClockWatchProc"]


class ClockWatchProc:
    """The running clock watch: the instants it has reported so far, read from its log."""

    def __init__(self, proc):
        self.proc = proc
        self._seen = 0

    def new_instants(self) -> list:
        """``(planned instant, sim time)`` pairs reported since the last call (complete lines only)."""
        try:
            text = (self.proc.log_dir / f"{self.proc.name}.log").read_text(errors="replace")
        except OSError:
            return []
        lines = text[: text.rfind("\n") + 1].splitlines()
        out = []
        for line in lines[self._seen:]:
            parts = line.split()
            if len(parts) == 3 and parts[0] == "at":
                try:
                    out.append((float(parts[1]), float(parts[2])))
                except ValueError:
                    continue
        self._seen = len(lines)
        return out


def timeouts(args) -> tuple:
    """(command timeout, neighbour timeout), s: the flags or the mode's defaults."""
    lockstep = args.mode == "lockstep"
    # Lockstep timeouts are generous: on a loaded 2-core machine a neighbour was measured 0.2 s late
    # (which made a segment drop its terms for 72 steps of a demo run); a real death costs them once.
    # Real time: silence of S seconds (or an expired lease) is the only death; late is not dead
    # (docs/GRAPH.md, "Real time"): a segment stopped for 0.2 s is late, one killed is dead.
    cmd_to = args.command_timeout if args.command_timeout is not None else (2.0 if lockstep else 0.5)
    nb_to = args.neighbour_timeout if args.neighbour_timeout is not None else (1.0 if lockstep else 0.4)
    return cmd_to, nb_to


class Graph:
    """The processes of one arm and their environment (the Python API behind the CLI).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed :func:`build_parser` arguments.
    spec : ModelSpec
    gains : GainSet
    out : Path
        Run directory.
    """

    def __init__(self, args, spec, gains, out: Path, log=print):
        from soft_arm.dds import client_env, participants_for, write_profile
        self.args, self.spec, self.gains, self.out, self.log = args, spec, gains, out, log
        n = spec.n
        self.n = n
        (out / "logs").mkdir(parents=True, exist_ok=True)
        (out / "stats").mkdir(exist_ok=True)
        plan, host = getattr(args, "plan_obj", None), getattr(args, "host_obj", None)
        self.plan, self.host = plan, host
        self.my_segments = list(host.segments) if host is not None else list(range(1, n + 1))
        with_sim = host is None or host.simulator
        per = args.layout == "process-per-segment"
        if plan is None:
            nproc = 1 + (n if per else 1) + (1 if getattr(args, "foxglove", None) else 0)
        else:
            # One id range for every address: the busiest host's processes (+1: its discovery server).
            nproc = max(plan.processes_on(h.name, per) for h in plan.hosts) + 2
        from spawner.plan import profile_kw
        self.profile = write_profile(out / "fastdds.xml", args.domain_id, participants_for(nproc),
                                     **profile_kw(args.plan_obj, args.host_obj, lease_s=getattr(args, "lease", None)))
        self.client_env = client_env(self.profile, args.domain_id)
        # What a tool on this host needs to see the whole graph (server mode: a super client).
        self.tools_env = dict(self.client_env)
        self.discovery_server = None
        if plan is not None and plan.discovery.mode == "server":
            tools = write_profile(out / "fastdds_tools.xml", args.domain_id, participants_for(nproc),
                                  **profile_kw(args.plan_obj, args.host_obj, server_tools=True,
                                             lease_s=getattr(args, "lease", None)))
            srv = plan.server_host
            self.tools_env.update(client_env(tools, args.domain_id))
            self.tools_env["ROS_DISCOVERY_SERVER"] = f"{srv.address}:{plan.discovery.port}"
            self.tools_env["ROS_SUPER_CLIENT"] = "TRUE"
        env = dict(os.environ)
        env.update(self.client_env)
        env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
        env["PYTHONUNBUFFERED"] = "1"
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.env = env
        cmd_to, nb_to = timeouts(args)
        py = sys.executable
        sim_params = {
            "gains_dir": str(gains.path.resolve()), "n_segments": n, "bc": spec.bc, "damping": spec.damping,
            "damping_model": spec.damping_model, "mode": args.mode, "duration": float(args.duration),
            "command_timeout_s": float(cmd_to), "start_timeout_s": float(args.start_timeout),
            "kick_segment": args.kick_segment,
            "kick_amplitude": float(args.kick_amplitude), "out_dir": str(out.resolve()),
            # The bag is the recorder's (its own process): the simulator subscribes to no state topic.
            "record_bag": bool(args.bag_in_simulator and not args.no_bag),
            "expect_recorder": not (args.no_bag or args.bag_in_simulator), "executor": args.executor,
            "recorder_records": getattr(args, "record", "aggregate"),
            "on_rogue": getattr(args, "on_rogue", "fault"),
            **({"progress_file": str((out / "progress.json").resolve())} if getattr(args, "progress", False) else {}),
            **{f.name: float(getattr(spec.params, f.name)) for f in dataclasses.fields(spec.params)},
            **({"w_max": float(args.w_max)} if args.w_max is not None else {}),
            **plant_params(args),
        }
        if plan is not None and plan.discovery.mode == "server" and host.name == plan.discovery.server_host:
            exe = Path(sys.executable).parent / "fast-discovery-server"
            self.discovery_server = Proc("discovery_server", [str(exe if exe.exists() else "fast-discovery-server"),
                                                              "-i", "0", "-l", host.address,
                                                              "-p", str(plan.discovery.port)],
                                         env, out / "logs")
        sim_params["gain_digest"] = getattr(args, "gain_digest", "") if plan is not None else ""
        self.sim = None if not with_sim else Proc("beam_simulator", [py, "-m", "soft_arm.beam_simulator", "--ros-args"]
                        + _params(sim_params), env, out / "logs")
        seg_common = {"u_max": float(args.u_max), "neighbour_timeout_s": float(nb_to), "mode": args.mode,
                      "reconfigure": not args.no_reconfigure, "recover_steps": int(args.recover_steps),
                      "on_rogue": getattr(args, "on_rogue", "fault")}
        record_all = getattr(args, "record", "aggregate") == "all"
        if record_all and not (args.no_bag or args.bag_in_simulator):
            seg_common["expect_recorder"] = True     # the recorder reads their state and command too
        if plan is not None:
            seg_common.update(gain_digest=getattr(args, "gain_digest", ""),
                              host_lost_timeout_s=float(plan.host_lost_timeout),
                              run_start_timeout_s=float(args.start_timeout))
        if args.use_sim_time:
            seg_common["use_sim_time"] = True
        from arm.names import gain_file_name, segment_label
        records_here = (host is None or host.recorder or (host.simulator and not any(h.recorder for h in plan.hosts)))
        self.recorder = None
        if records_here and not (args.no_bag or args.bag_in_simulator):
            rec = {"n_segments": n, "out_dir": str(out.resolve()),
                   # zstd costs a few ms per 1 MB chunk; lz4 several times less (real time).
                   "compression": "zstd" if args.mode == "lockstep" else "lz4", "count_from_start": True,
                   "record": "all" if record_all else "aggregate", "control_rate_hz": float(gains.rate_hz)}
            if plan is not None:
                rec.update(host_lost_timeout_s=float(plan.host_lost_timeout),
                           run_start_timeout_s=float(args.start_timeout))
            self.recorder = Proc("recorder", [py, "-m", "soft_arm.recorder", "--ros-args"] + _params(rec),
                                 env, out / "logs")
            if record_all:
                self.recorder.sched = ("nice", 10)   # 3N + 7 readers: below the loop
        self.segments = []
        mine = self.my_segments
        if not mine:
            pass
        elif args.layout == "process-per-segment":
            for i in mine:
                label = segment_label(i, n)
                p = dict(seg_common, stats_file=str((out / "stats" / f"{label}.json").resolve()))
                argv = [py, "-m", "soft_arm.segment_node", "--executor", args.executor, "--ros-args",
                        "-r", f"__node:={label}", "-r", "__ns:=/arm",
                        "--params-file", str((gains.path / gain_file_name(i, n)).resolve())] + _params(p)
                self.segments.append(Proc(label, argv, env, out / "logs"))
        else:
            argv = [py, "-m", "soft_arm.segment_node", "--segments", ",".join(map(str, mine)), "--n", str(n),
                    "--executor", args.executor, "--ros-args"]
            for i in mine:
                argv += ["--params-file", str((gains.path / gain_file_name(i, n)).resolve())]
            # One stats file per node: rclpy applies a '-p' to every node of the process, so the
            # per-node file name comes from a params file.
            extra = out / "segment_params.yaml"
            import yaml
            doc = {f"/arm/{segment_label(i, n)}": {"ros__parameters": dict(
                seg_common, stats_file=str((out / 'stats' / f'{segment_label(i, n)}.json').resolve()))}
                for i in mine}
            extra.write_text(yaml.safe_dump(doc, sort_keys=False))
            argv += ["--params-file", str(extra.resolve())]
            self.segments.append(Proc("segments", argv, env, out / "logs"))

        self.bridge = None
        if getattr(args, "foxglove", None):
            from spawner.flags import parse_foxglove
            host, port = parse_foxglove(args.foxglove)
            bridge_params = {"host": host, "port": port, "n_segments": n, "control_rate_hz": float(gains.rate_hz),
                             "port_file": str((out / "foxglove.json").resolve()), "executor": args.executor}
            # The bridge lists the whole graph: in discovery-server mode only a super client sees it.
            bridge_env = dict(env, **self.tools_env)
            self.bridge = Proc("foxglove_bridge", [py, "-m", "soft_arm.foxglove_bridge", "--ros-args"]
                               + _params(bridge_params), bridge_env, out / "logs")
        if plan is not None and plan.security == "tls":
            from spawner.tls import apply
            apply(self)            # every process its own TLS listening profile (spawner.tls)

    def start_clock_watch(self):
        """Start the clock watch for the ``--kill`` / ``--kick-at`` instants (None if there are none)."""
        at = sorted({t for t, _ in getattr(self.args, "kill_plan", [])})
        kicks = list(getattr(self.args, "kick_at", []))
        if not at and not kicks:
            return None
        argv = [sys.executable, "-m", "soft_arm.clock_watch", "--at", *map(repr, at), "--kick-at",
                *map(repr, kicks), "--ros-args"]
        return ClockWatchProc(Proc("clock_watch", argv, self.env, self.out / "logs").start())

    @property
    def procs(self):
        return ([self.sim] if self.sim is not None else []) + self.segments + (
            [self.recorder] if self.recorder is not None else []) + (
            [self.discovery_server] if self.discovery_server is not None else []) + (
            [self.bridge] if self.bridge is not None else [])

    def bridge_url(self):
        """The bridge's ``ws://host:port`` once it listens (its port file), else None."""
        try:
            return json.loads((self.out / "foxglove.json").read_text())["url"]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def segment_proc(self, seg: int):
        """The process of segment ``seg`` on this host (None if it runs elsewhere or shares a process)."""
        if self.args.layout != "process-per-segment" or seg not in self.my_segments:
            return None
        return self.segments[self.my_segments.index(seg)]

    def export_lines(self) -> str:
        return "\n".join(f"export {k}={shlex.quote(v)}" for k, v in self.tools_env.items()
                         if k.startswith(("ROS_", "RMW_", "FASTRTPS_", "FASTDDS_", "OPENSSL_CONF")))

    def write_state(self, state: str):
        from common.atomic import write_json_atomic
        write_json_atomic(self.out / "spawn.json", {
            "state": state, "spawner_pid": os.getpid(), "n": self.n, "mode": self.args.mode,
            "layout": self.args.layout, "domain_id": self.args.domain_id, "env": self.tools_env,
            "host": self.host.name if self.host is not None else None,
            "gains_dir": str(self.gains.path.resolve()),
            "pids": {p.name: p.pid for p in self.procs}, "starts": {p.name: p.starts for p in self.procs}})


def _params(d: dict) -> list:
    out = []
    for k, v in d.items():
        if isinstance(v, bool):
            s = "true" if v else "false"
        elif isinstance(v, float):
            s = ".inf" if v == float("inf") else repr(v)
        elif isinstance(v, str):
            s = json.dumps(v)  # quoted: a YAML string whatever it looks like
        else:
            s = str(v)
        out += ["-p", f"{k}:={s}"]
    return out


def plant_params(args) -> dict:
    """The simulator's plant parameters (``arm.node_params.SIMULATOR_PARAMS``) from the spawner's plant flags."""
    from sim.cli import plant_from_args
    kind, ic, amplitude, env, rod = plant_from_args(args)
    return {"plant": kind, "initial_condition": ic, "amplitude": 0.0 if amplitude is None else float(amplitude),
            "gravity": [float(v) for v in env.gravity], "fluid_density": env.fluid_density,
            "added_mass": env.added_mass, "drag": env.drag,
            "elements_per_segment": int(rod.get("elements_per_segment", 0))}
