"""The processes of one arm and their environment."""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import sys
from pathlib import Path

import yaml

from arm.names import gain_file_name, segment_label
from common.atomic import write_json_atomic
from common.pythonpath import child_pythonpath
from spawner.flags import parse_foxglove
from spawner.plan import profile_kw
from spawner.supervise import Proc
from spawner.tls import apply
from soft_arm.dds import client_env, participants_for, write_profile

__all__ = ["Graph", "ClockWatchProc"]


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


class Graph:
    """The processes of one arm on this host and their environment (the Python API behind the CLI).

    Built, not started: the run loop (:mod:`spawner.runloop`) starts and stops the processes.

    Parameters
    ----------
    settings : spawner.settings.Settings
        The checked run (``settings.out`` is the run directory).
    spec : ModelSpec
    gains : GainSet
    log : callable
        Prints one line (the spawner's ``say``).
    gain_digest : str
        ``sha256:<hex>`` of the gains' K.npz (``spawner.preflight.check_plan_gains``): the start
        handshake of a plan's segments carries it.
    """

    def __init__(self, settings, spec, gains, log=print, gain_digest: str = ""):
        self.settings, self.spec, self.gains, self.log = settings, spec, gains, log
        self.out = out = settings.out
        self.n = spec.n
        (out / "logs").mkdir(parents=True, exist_ok=True)
        (out / "stats").mkdir(exist_ok=True)
        self.plan, self.host = settings.plan, settings.host
        self.my_segments = list(self.host.segments) if self.host is not None else list(range(1, self.n + 1))
        self.gain_digest = gain_digest if self.plan is not None else ""
        self._environment()
        self.discovery_server = self._discovery_server()
        self.sim = self._simulator() if self.host is None or self.host.simulator else None
        self.recorder = self._recorder() if settings.records_here else None
        self.segments = self._segments()
        self.bridge = self._bridge() if settings.foxglove else None
        if self.plan is not None and self.plan.security == "tls":
            apply(self)            # every process its own TLS listening profile (spawner.tls)

    def _environment(self):
        """The DDS profiles and the environments of the children (``env``) and of a tool (``tools_env``)."""
        s, plan, out = self.settings, self.plan, self.out
        if plan is None:
            nproc = 1 + (self.n if s.per_segment else 1) + (1 if s.foxglove else 0)
        else:
            # One id range for every address: the busiest host's processes (+1: its discovery server).
            nproc = max(plan.processes_on(h.name, s.per_segment) for h in plan.hosts) + 2
        self.profile = write_profile(out / "fastdds.xml", s.domain_id, participants_for(nproc),
                                     **profile_kw(plan, self.host, lease_s=s.lease))
        self.client_env = client_env(self.profile, s.domain_id)
        # What a tool on this host needs to see the whole graph (server mode: a super client).
        self.tools_env = dict(self.client_env)
        if plan is not None and plan.discovery.mode == "server":
            tools = write_profile(out / "fastdds_tools.xml", s.domain_id, participants_for(nproc),
                                  **profile_kw(plan, self.host, server_tools=True, lease_s=s.lease))
            srv = plan.server_host
            self.tools_env.update(client_env(tools, s.domain_id))
            self.tools_env["ROS_DISCOVERY_SERVER"] = f"{srv.address}:{plan.discovery.port}"
            self.tools_env["ROS_SUPER_CLIENT"] = "TRUE"
        env = dict(os.environ)
        env.update(self.client_env)
        env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
        env["PYTHONUNBUFFERED"] = "1"
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.env = env

    def _discovery_server(self):
        """The fast-discovery-server of a plan in server mode, on its server host (None elsewhere)."""
        plan, host = self.plan, self.host
        if plan is None or plan.discovery.mode != "server" or host.name != plan.discovery.server_host:
            return None
        exe = Path(sys.executable).parent / "fast-discovery-server"
        return Proc("discovery_server", [str(exe if exe.exists() else "fast-discovery-server"), "-i", "0",
                                         "-l", host.address, "-p", str(plan.discovery.port)],
                    self.env, self.out / "logs")

    def _simulator(self):
        s, spec, out = self.settings, self.spec, self.out
        params = {
            "gains_dir": str(self.gains.path.resolve()), "n_segments": self.n, "bc": spec.bc,
            "damping": spec.damping, "damping_model": spec.damping_model, "mode": s.mode,
            "duration": float(s.duration), "command_timeout_s": float(s.command_timeout),
            "actuator_period_s": float(s.actuator_period),
            "start_timeout_s": float(s.start_timeout), "kick_segment": s.kick_segment,
            "kick_amplitude": float(s.kick_amplitude), "out_dir": str(out.resolve()),
            # The bag is the recorder's (its own process): the simulator subscribes to no state topic.
            "expect_recorder": s.bag, "executor": s.executor, "on_rogue": s.on_rogue,
            "recorder_records": s.record,
            **({"progress_file": str((out / "progress.json").resolve())} if s.progress else {}),
            **{f.name: float(getattr(spec.params, f.name)) for f in dataclasses.fields(spec.params)},
            **({"w_max": float(s.w_max)} if s.w_max is not None else {}),
            **s.plant,
            "gain_digest": self.gain_digest,
        }
        return Proc("beam_simulator", [sys.executable, "-m", "soft_arm.beam_simulator", "--ros-args"]
                    + _params(params), self.env, out / "logs")

    def _recorder(self):
        s, out = self.settings, self.out
        rec = {"n_segments": self.n, "out_dir": str(out.resolve()),
               # zstd costs a few ms per 1 MB chunk; lz4 several times less (real time).
               "compression": "zstd" if s.mode == "lockstep" else "lz4", "count_from_start": True,
               "record": s.record, "control_rate_hz": float(self.gains.rate_hz)}
        if self.plan is not None:
            rec.update(host_lost_timeout_s=float(self.plan.host_lost_timeout),
                       run_start_timeout_s=float(s.start_timeout))
        proc = Proc("recorder", [sys.executable, "-m", "soft_arm.recorder", "--ros-args"] + _params(rec),
                    self.env, out / "logs")
        if s.record == "all":
            proc.sched = ("nice", 10)      # 3N + 7 readers: below the loop
        return proc

    def _segment_params(self) -> dict:
        """The parameters every segment node of this host gets (besides its gain file)."""
        s = self.settings
        p = {"u_max": float(s.u_max), "neighbour_timeout_s": float(s.neighbour_timeout), "mode": s.mode,
             "reconfigure": s.reconfigure, "recover_steps": int(s.recover_steps), "on_rogue": s.on_rogue}
        if s.bag and s.record == "all":
            p["expect_recorder"] = True     # the recorder reads their state and command too
        if self.plan is not None:
            p.update(gain_digest=self.gain_digest, host_lost_timeout_s=float(self.plan.host_lost_timeout),
                     run_start_timeout_s=float(s.start_timeout))
        if s.use_sim_time:
            p["use_sim_time"] = True
        return p

    def _segments(self) -> list:
        """One process per segment of this host, or one process of all of them (``--layout one-process``)."""
        s, n, out, mine = self.settings, self.n, self.out, self.my_segments
        if not mine:
            return []
        common = self._segment_params()
        py, gains = sys.executable, self.gains.path

        def stats(i):
            return str((out / "stats" / f"{segment_label(i, n)}.json").resolve())
        if s.per_segment:
            procs = []
            for i in mine:
                label = segment_label(i, n)
                argv = [py, "-m", "soft_arm.segment_node", "--executor", s.executor, "--ros-args",
                        "-r", f"__node:={label}", "-r", "__ns:=/arm",
                        "--params-file", str((gains / gain_file_name(i, n)).resolve())]
                procs.append(Proc(label, argv + _params(dict(common, stats_file=stats(i))), self.env, out / "logs"))
            return procs
        argv = [py, "-m", "soft_arm.segment_node", "--segments", ",".join(map(str, mine)), "--n", str(n),
                "--executor", s.executor, "--ros-args"]
        for i in mine:
            argv += ["--params-file", str((gains / gain_file_name(i, n)).resolve())]
        # One stats file per node: rclpy applies a '-p' to every node of the process, so the
        # per-node file name comes from a params file.
        extra = out / "segment_params.yaml"
        doc = {f"/arm/{segment_label(i, n)}": {"ros__parameters": dict(common, stats_file=stats(i))} for i in mine}
        extra.write_text(yaml.safe_dump(doc, sort_keys=False))
        argv += ["--params-file", str(extra.resolve())]
        return [Proc("segments", argv, self.env, out / "logs")]

    def _bridge(self):
        host, port = parse_foxglove(self.settings.foxglove)
        params = {"host": host, "port": port, "n_segments": self.n, "control_rate_hz": float(self.gains.rate_hz),
                  "port_file": str((self.out / "foxglove.json").resolve()), "executor": self.settings.executor}
        # The bridge lists the whole graph: in discovery-server mode only a super client sees it.
        return Proc("foxglove_bridge", [sys.executable, "-m", "soft_arm.foxglove_bridge", "--ros-args"]
                    + _params(params), dict(self.env, **self.tools_env), self.out / "logs")

    def start_clock_watch(self):
        """Start the clock watch for the ``--kill`` / ``--kick-at`` instants (None if there are none)."""
        at = sorted({t for t, _ in self.settings.kills})
        kicks = list(self.settings.kick_at)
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
        if not self.settings.per_segment or seg not in self.my_segments:
            return None
        return self.segments[self.my_segments.index(seg)]

    def export_lines(self) -> str:
        return "\n".join(f"export {k}={shlex.quote(v)}" for k, v in self.tools_env.items()
                         if k.startswith(("ROS_", "RMW_", "FASTRTPS_", "FASTDDS_", "OPENSSL_CONF")))

    def write_state(self, state: str):
        write_json_atomic(self.out / "spawn.json", {
            "state": state, "spawner_pid": os.getpid(), "n": self.n, "mode": self.settings.mode,
            "layout": self.settings.layout, "domain_id": self.settings.domain_id, "env": self.tools_env,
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
