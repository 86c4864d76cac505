#!/usr/bin/env python3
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
import ctypes
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PKG_SRC = ROOT / "ros2_ws" / "src" / "soft_arm"
for p in (str(PKG_SRC), str(ROOT)):
    if p not in sys.path:
        sys.path.insert(0, p)

from sim.cli import add_model_arguments, spec_from_args  # noqa: E402
from sim.errors import GainFileError, ParameterError, SoftArmError  # noqa: E402

__all__ = ["main", "build_parser", "Graph", "default_gains_dir", "synthesis_command"]

CONFIG = PKG_SRC / "config"
GRACE_S = 5.0


def default_gains_dir(n: int) -> Path:
    """Where the shipped gains for N segments live: ``ros2_ws/src/soft_arm/config/gains_nN``."""
    return CONFIG / f"gains_n{n}"


def synthesis_command(spec, out) -> list:
    """The command that designs gains for this model into ``out``."""
    cmd = [sys.executable, "-m", "synthesis", "--n", str(spec.n), "--bc", spec.bc, "--out", str(out)]
    if spec.damping:
        cmd += ["--damping", repr(spec.damping), "--damping-model", spec.damping_model]
    from sim.params import BeamParams
    base = BeamParams()
    for f in ("E", "rho", "D", "L", "A_c", "I"):
        if getattr(spec.params, f) != getattr(base, f):
            cmd += [f"--{f}", repr(getattr(spec.params, f))]
    return cmd


def build_parser() -> argparse.ArgumentParser:
    from sim.cli import ArgumentParser
    p = ArgumentParser(prog="spawn.py", description=__doc__.split("\n\n")[0])
    add_model_arguments(p, n_default=40)
    p.add_argument("--gains", default=None, help="gain directory (default ros2_ws/src/soft_arm/config/gains_nN)")
    p.add_argument("--synthesize", action="store_true", help="design the gains first if the directory is missing")
    p.add_argument("--duration", type=float, default=20.0, help="sim time to run, s (0: until stopped; default 20)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--layout", choices=("process-per-segment", "one-process"), default="process-per-segment",
                   help="one process per segment (default, the faithful layout) or all segments in one process")
    p.add_argument("--out", default=None, help="run directory (default runs/<time>); must not hold a run")
    p.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID of the graph (default 0)")
    p.add_argument("--respawn", action="store_true", help="restart a segment process that dies")
    p.add_argument("--u-max", type=float, default=float("inf"), help="actuator limit |u_i|, m/s^2 (default none)")
    p.add_argument("--command-timeout", type=float, default=None,
                   help="simulator's wait for a command, s (default 2.0 lockstep, 0.1 realtime)")
    p.add_argument("--neighbour-timeout", type=float, default=None,
                   help="segment's wait for a neighbour, s (default 1.0 lockstep, 0.05 realtime; "
                        "must be shorter than --command-timeout)")
    p.add_argument("--executor", choices=("events", "single"), default="events")
    p.add_argument("--use-sim-time", action="store_true",
                   help="segment nodes follow /clock (costs one more delivery per segment per step; their "
                        "logic uses the message stamps either way)")
    p.add_argument("--no-bag", action="store_true", help="do not record the bag")
    p.add_argument("--no-plot", action="store_true", help="do not write response.png")
    p.add_argument("--initial-condition", choices=("paper", "zero"), default="paper")
    p.add_argument("--kick-segment", type=int, default=0, help="segment of the kick service (0: tip)")
    p.add_argument("--kick-amplitude", type=float, default=0.1, help="kick service velocity step, m/s")
    p.add_argument("--start-timeout", type=float, default=120.0, help="wall time for the graph to come up, s")
    p.add_argument("--wall-timeout", type=float, default=0.0, help="stop after this wall time, s (0: none)")
    p.add_argument("--skip-check", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--quiet", action="store_true", help="summary only")
    return p


# -- processes ------------------------------------------------------------------------------
_libc = None


def _child_setup():
    """In the child: die with the spawner (no orphans even if the spawner is SIGKILLed)."""
    global _libc
    try:
        _libc = _libc or ctypes.CDLL("libc.so.6", use_errno=True)
        _libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class Proc:
    """One child process of the graph."""

    def __init__(self, name, argv, env, log_dir):
        self.name, self.argv, self.env, self.log_dir = name, argv, env, log_dir
        self.popen = None
        self.starts = 0
        self.failures = []       # exit codes of unexpected exits
        self.signalled = False   # we asked it to stop

    def start(self):
        self.starts += 1
        suffix = "" if self.starts == 1 else f".{self.starts}"
        log = open(self.log_dir / f"{self.name}{suffix}.log", "wb")
        self.popen = subprocess.Popen(self.argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=_child_setup)
        log.close()
        return self

    @property
    def pid(self):
        return self.popen.pid if self.popen else None

    def poll(self):
        return self.popen.poll() if self.popen else None

    def log_tail(self, lines=5):
        suffix = "" if self.starts <= 1 else f".{self.starts}"
        try:
            text = (self.log_dir / f"{self.name}{suffix}.log").read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


def stop_all(procs, grace=GRACE_S, log=print):
    """SIGINT, then SIGTERM, then SIGKILL after ``grace`` s each; returns names that needed SIGKILL."""
    live = [p for p in procs if p.popen and p.poll() is None]
    killed = []
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
        for p in live:
            p.signalled = True
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        t_end = time.monotonic() + wait
        while live and time.monotonic() < t_end:
            live = [p for p in live if p.poll() is None]
            time.sleep(0.05)
        if not live:
            break
        if sig == signal.SIGTERM:
            killed = [p.name for p in live]
            for p in live:  # stack dump into the node's log (soft_arm.runtime registers SIGUSR1)
                try:
                    os.kill(p.pid, signal.SIGUSR1)
                except ProcessLookupError:
                    pass
            time.sleep(0.5)
            log(f"warning: {', '.join(killed)} did not stop on SIGINT/SIGTERM: SIGKILL (stacks in their logs)")
    for p in procs:
        if p.popen:
            try:
                p.popen.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
    return killed


# -- /dev/shm ---------------------------------------------------------------------------------
def _shm_in_use() -> set:
    """Paths under /dev/shm mapped or open by any process we can inspect."""
    used = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    if "/dev/shm/" in line:
                        used.add(line.split(None, 5)[-1].strip().removesuffix(" (deleted)"))
            for fd in os.listdir(f"/proc/{pid}/fd"):
                try:
                    t = os.readlink(f"/proc/{pid}/fd/{fd}")
                except OSError:
                    continue
                if t.startswith("/dev/shm/"):
                    used.add(t)
        except OSError:
            continue
    return used


def shm_snapshot() -> set:
    try:
        return set(os.listdir("/dev/shm"))
    except OSError:
        return set()


def clean_shm(before: set) -> list:
    """Remove Fast DDS shared-memory files that appeared since ``before`` and nobody uses any more."""
    new = [f for f in shm_snapshot() - before if "fastrtps" in f or "fastdds" in f]
    if not new:
        return []
    used = _shm_in_use()
    removed = []
    for f in new:
        path = f"/dev/shm/{f}"
        if path in used:
            continue
        try:
            os.unlink(path)
            removed.append(f)
        except OSError:
            pass
    return removed


# -- the graph ----------------------------------------------------------------------------------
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
        nproc = 1 + (n if args.layout == "process-per-segment" else 1)
        self.profile = write_profile(out / "fastdds.xml", args.domain_id, participants_for(nproc))
        self.client_env = client_env(self.profile, args.domain_id)
        env = dict(os.environ)
        env.update(self.client_env)
        env["PYTHONPATH"] = os.pathsep.join([str(PKG_SRC), str(ROOT)] + (
            [env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        env["PYTHONUNBUFFERED"] = "1"
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.env = env
        lockstep = args.mode == "lockstep"
        # Lockstep timeouts are generous: on a loaded 2-core machine a neighbour was measured 0.2 s late
        # (which made a segment drop its terms for 72 steps of a demo run); a real death costs them once.
        cmd_to = args.command_timeout if args.command_timeout is not None else (2.0 if lockstep else 0.1)
        nb_to = args.neighbour_timeout if args.neighbour_timeout is not None else (1.0 if lockstep else 0.05)
        if not nb_to < cmd_to:
            raise ParameterError("--neighbour-timeout", nb_to, f"must be shorter than --command-timeout ({cmd_to})")
        py = sys.executable
        sim_params = {
            "gains_dir": str(gains.path.resolve()), "n_segments": n, "bc": spec.bc, "damping": spec.damping,
            "damping_model": spec.damping_model, "mode": args.mode, "duration": float(args.duration),
            "command_timeout_s": float(cmd_to), "start_timeout_s": float(args.start_timeout),
            "initial_condition": args.initial_condition, "kick_segment": args.kick_segment,
            "kick_amplitude": float(args.kick_amplitude), "out_dir": str(out.resolve()),
            "record_bag": not args.no_bag, "executor": args.executor,
            **{f: float(getattr(spec.params, f)) for f in ("E", "rho", "D", "L", "A_c", "I")},
        }
        self.sim = Proc("beam_simulator", [py, "-m", "soft_arm.beam_simulator", "--ros-args"]
                        + _params(sim_params), env, out / "logs")
        seg_common = {"u_max": float(args.u_max), "neighbour_timeout_s": float(nb_to)}
        if args.use_sim_time:
            seg_common["use_sim_time"] = True
        from arm.names import gain_file_name, segment_label
        self.segments = []
        if args.layout == "process-per-segment":
            for i in range(1, n + 1):
                label = segment_label(i, n)
                p = dict(seg_common, stats_file=str((out / "stats" / f"{label}.json").resolve()))
                argv = [py, "-m", "soft_arm.segment_node", "--executor", args.executor, "--ros-args",
                        "-r", f"__node:={label}", "-r", "__ns:=/arm",
                        "--params-file", str((gains.path / gain_file_name(i, n)).resolve())] + _params(p)
                self.segments.append(Proc(label, argv, env, out / "logs"))
        else:
            argv = [py, "-m", "soft_arm.segment_node", "--segments", f"1-{n}", "--n", str(n),
                    "--executor", args.executor, "--ros-args"]
            for i in range(1, n + 1):
                argv += ["--params-file", str((gains.path / gain_file_name(i, n)).resolve())]
            # One stats file per node: rclpy applies a '-p' to every node of the process, so the
            # per-node file name comes from a params file.
            extra = out / "segment_params.yaml"
            import yaml
            doc = {f"/arm/{segment_label(i, n)}": {"ros__parameters": dict(
                seg_common, stats_file=str((out / 'stats' / f'{segment_label(i, n)}.json').resolve()))}
                for i in range(1, n + 1)}
            extra.write_text(yaml.safe_dump(doc, sort_keys=False))
            argv += ["--params-file", str(extra.resolve())]
            self.segments.append(Proc("segments", argv, env, out / "logs"))

    @property
    def procs(self):
        return [self.sim] + self.segments

    def export_lines(self) -> str:
        return "\n".join(f"export {k}={shlex.quote(v)}" for k, v in self.client_env.items()
                         if k.startswith(("ROS_", "RMW_", "FASTRTPS_", "FASTDDS_")))

    def write_state(self, state: str):
        from soft_arm.runtime import write_json_atomic
        write_json_atomic(self.out / "spawn.json", {
            "state": state, "spawner_pid": os.getpid(), "n": self.n, "mode": self.args.mode,
            "layout": self.args.layout, "domain_id": self.args.domain_id, "env": self.client_env,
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


def check_gains(args, spec):
    """Run the synthesis check verb on the gain directory; returns the GainSet (exit-2 errors raised)."""
    from synthesis.gains import read_gain_dir
    path = Path(args.gains) if args.gains else default_gains_dir(spec.n)
    if not path.is_dir():
        cmd = synthesis_command(spec, path)
        if not args.synthesize:
            raise GainFileError(path, "", "no gain directory for this N; make it with: "
                                + " ".join(shlex.quote(c) for c in cmd) + "  (or pass --synthesize)")
        print(f"synthesising gains: {' '.join(shlex.quote(c) for c in cmd)}", flush=True)
        r = subprocess.run(cmd)
        if r.returncode != 0:
            raise GainFileError(path, "", f"synthesis failed with exit status {r.returncode}")
    if not args.skip_check:
        r = subprocess.run([sys.executable, "-m", "synthesis", "check", str(path), "--n", str(spec.n),
                            "--bc", spec.bc], capture_output=True, text=True,
                           env=dict(os.environ, PYTHONPATH=os.pathsep.join(
                               [str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))))
        if r.returncode != 0:
            line = (r.stderr.strip().splitlines() or [f"exit status {r.returncode}"])[-1]
            raise GainFileError(path, "", f"synthesis check failed: {line.removeprefix('error: ')}")
        if not args.quiet:
            print(f"gains: {r.stdout.strip()}", flush=True)
    gs = read_gain_dir(path, n=spec.n, model_hash=spec.hash)
    return gs


# -- summary ----------------------------------------------------------------------------------
def offline_replay(spec, K, dt, steps, x0, events):
    """The offline discrete closed loop (``sim.simulate.simulate``) over the same steps and events.

    ``events`` rows (step, kind, segment, amplitude): kind 0 reset to ``x0``, 1 velocity kick.
    Returns X, shape (steps+1, 2N).
    """
    from sim.simulate import simulate
    n = spec.n
    X = np.empty((steps + 1, 2 * n))
    X[0] = x0
    bounds = sorted({int(e[0]) for e in events if 0 < int(e[0]) <= steps})
    start = 0
    xs = np.asarray(x0, dtype=float)
    for b in bounds + [steps]:
        if b > start:
            tr = simulate(spec, K, dt=dt, T=(b - start) * dt, x0=xs)
            X[start:b + 1] = tr.x[: b - start + 1]
        if b == steps:
            break
        xs = X[b].copy()
        for e in events:
            if int(e[0]) == b:
                if int(e[1]) == 0:
                    xs = np.asarray(x0, dtype=float).copy()
                else:
                    xs[n + int(e[2]) - 1] += float(e[3])
        X[b] = xs
        start = b
    return X


def _counts(d):
    return int(sum(d.values())) if d else 0


def summarise(out, spec, gains, args, *, t_spawn, hung=(), shm_removed=(), failed=(), plot=True) -> dict:
    """Read run.npz and the counters, compare with the offline loop, write summary.json and response.png."""
    from sim.simulate import tip_settling_time
    from soft_arm.runtime import write_json_atomic
    out = Path(out)
    z = np.load(out / "run.npz")
    t, x, u = z["t"], z["x"], z["u"]
    steps = u.shape[0]
    n = spec.n
    sim = json.loads((out / "simulator.json").read_text())
    seg_stats = []
    for f in sorted((out / "stats").glob("*.json")):
        try:
            seg_stats.append(json.loads(f.read_text()))
        except (OSError, ValueError):
            pass
    s = {"n": n, "mode": args.mode, "layout": args.layout, "steps": int(steps), "sim_time_s": float(steps * z["dt"]),
         "dt_s": float(z["dt"]), "gains_dir": str(gains.path), "model_hash": spec.hash}
    if steps:
        X_off = offline_replay(spec, gains.K, float(z["dt"]), steps, z["x0"], z["events"])
        scale = float(np.max(np.abs(X_off)))
        s["max_abs_dev_offline"] = float(np.max(np.abs(x[: steps + 1] - X_off)))
        s["rel_dev_offline"] = s["max_abs_dev_offline"] / scale if scale > 0 else float("nan")
        s["tip_settling_s"] = tip_settling_time(t[: steps + 1], x[: steps + 1, n - 1])
        s["tip_settling_offline_s"] = tip_settling_time(t[: steps + 1], X_off[:, n - 1])
        s["max_abs_u"] = float(np.max(np.abs(u)))
        pub, res = z["pub_wall"], z["res_wall"]
        lat = res[:steps] - pub[:steps]
        s["step_latency_ms_median"] = float(np.median(lat) * 1e3)
        s["step_latency_ms_p99"] = float(np.percentile(lat, 99) * 1e3)
        span = res[steps - 1] - pub[0]
        s["steps_per_s"] = float(steps / span) if span > 0 else float("nan")
    if sim.get("t_first_step_wall"):
        s["time_to_first_step_s"] = float(sim["t_first_step_wall"] - t_spawn)
    s["late_periods"] = sim.get("late_periods", 0)
    s["missing_periods"] = sim.get("missing_periods", 0)
    s["late_commands"] = _counts(sim.get("late", {}))
    s["missing_commands"] = _counts(sim.get("missing", {}))
    s["segments_declared_dead"] = sorted(int(k) for k in sim.get("deaths", {}))
    s["dropped_at_simulator"] = {**sim.get("dropped", {}), **{f"malformed_{k}": v for k, v in sim.get("malformed", {}).items()}}
    drops, mal = {}, {}
    for st in seg_stats:
        for k, v in st.get("dropped", {}).items():
            drops[k] = drops.get(k, 0) + v
        for k, v in st.get("malformed", {}).items():
            mal[k] = mal.get(k, 0) + v
    s["dropped_at_segments"] = drops
    s["malformed_at_segments"] = mal
    s["saturated_steps"] = int(sum(st.get("saturated", 0) for st in seg_stats))
    s["steps_with_dropped_neighbour_terms"] = int(sum(st.get("steps_with_dropped_terms", 0) for st in seg_stats))
    s["segment_stats_files"] = len(seg_stats)
    s["events"] = sim.get("events", [])
    s["bag"] = str(out / "bag") if (out / "bag" / "metadata.yaml").exists() else None
    s["bag_messages"] = sim.get("bag_messages", 0)
    s["hung_at_stop"] = list(hung)
    s["shm_files_removed"] = len(shm_removed)
    s["failed"] = list(failed)
    if plot and steps:
        s["png"] = str(plot_response(out / "response.png", t[: steps + 1], x[: steps + 1], u, X_off, spec, s))

    def f(key, fmt=".3g", unit=""):
        v = s.get(key)
        return "n/a" if v is None else (format(v, fmt) + unit)
    s["text"] = (
        f"summary: N={n} {args.mode} {args.layout}: {steps} steps ({f('sim_time_s', '.2f', ' s')} sim), "
        f"{f('steps_per_s', '.1f')} steps/s, step latency median {f('step_latency_ms_median', '.2f', ' ms')} "
        f"p99 {f('step_latency_ms_p99', '.2f', ' ms')}, first step after {f('time_to_first_step_s', '.1f', ' s')}\n"
        f"  tip settling {f('tip_settling_s', '.2f', ' s')} (offline {f('tip_settling_offline_s', '.2f', ' s')}), "
        f"max|u| {f('max_abs_u', '.4g', ' m/s^2')}, deviation from offline max|dx| {f('max_abs_dev_offline', '.3g', ' m')} "
        f"= {f('rel_dev_offline', '.3g')} x max|x|\n"
        f"  late periods {s['late_periods']} (late commands {s['late_commands']}), missing commands "
        f"{s['missing_commands']}, dead {s['segments_declared_dead']}, dropped: simulator "
        f"{s['dropped_at_simulator']} segments {drops} malformed {mal}, saturated steps {s['saturated_steps']}\n"
        f"  bag {s['bag']} ({s['bag_messages']} messages), png {s.get('png')}, out {out}")
    write_json_atomic(out / "summary.json", {k: v for k, v in s.items() if k != "text"})
    return s


def plot_response(path, t, x, u, x_off, spec, s):
    """Closed-loop response in the style of the paper's Figs. 3b-5b: w(x_j, t), tip, commands."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sim.beam import node_positions
    n = spec.n
    xs = node_positions(spec)
    fig = plt.figure(figsize=(11, 7.5))
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    stride = max(1, len(t) // 200)
    T, Xp = np.meshgrid(t[::stride], xs, indexing="ij")
    ax.plot_surface(T, Xp, x[::stride, :n], cmap="viridis", linewidth=0, antialiased=False)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("x (m)")
    ax.set_zlabel("w (m)")
    ax.set_title(f"closed-loop response over the node graph, N={n}")
    ax2 = fig.add_subplot(2, 2, 2)
    im = ax2.pcolormesh(t[::stride], xs, x[::stride, :n].T, shading="auto", cmap="RdBu_r")
    fig.colorbar(im, ax=ax2, label="w (m)")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("x (m)")
    ax2.set_title("displacement w(x_j, t)")
    ax3 = fig.add_subplot(2, 2, 3)
    ax3.plot(t, x[:, n - 1], label="node graph")
    ax3.plot(t, x_off[:, n - 1], "--", label="offline closed loop")
    band = 0.05 * abs(x[0, n - 1])
    ax3.axhspan(-band, band, color="0.85", label="5 % band")
    ax3.set_xlabel("t (s)")
    ax3.set_ylabel("tip w_N (m)")
    ax3.set_title(f"tip: settles in {s.get('tip_settling_s', float('nan')):.2f} s")
    ax3.legend(fontsize=8)
    ax4 = fig.add_subplot(2, 2, 4)
    for i in sorted({0, n // 4, n // 2, 3 * n // 4, n - 1}):
        ax4.plot(t[:-1], u[:, i], lw=0.8, label=f"u_{i + 1}")
    ax4.set_xlabel("t (s)")
    ax4.set_ylabel("u (m/s^2)")
    ax4.set_title("commands")
    ax4.legend(fontsize=8)
    fig.tight_layout()
    tmp = Path(path).with_name("." + Path(path).name + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
    spec = spec_from_args(args)
    if not 0 <= args.domain_id <= 232:
        raise ParameterError("--domain-id", args.domain_id, "must be in 0..232")
    if not (args.duration >= 0 and args.duration < 1e7):
        raise ParameterError("--duration", args.duration, "must be >= 0 s")
    say = (lambda *a, **k: None) if args.quiet else (lambda *a, **k: print(*a, **k, flush=True))
    gains = check_gains(args, spec)
    out = Path(args.out) if args.out else ROOT / "runs" / time.strftime("%Y%m%d-%H%M%S")
    if (out / "run.npz").exists() or (out / "bag").exists():
        raise ParameterError("--out", str(out), "already holds a run (choose another directory)")
    out.mkdir(parents=True, exist_ok=True)
    shm_before = shm_snapshot()
    g = Graph(args, spec, gains, out, log=say)
    say(f"# graph of {spec.n} segments, {args.mode}, {args.layout}, domain {args.domain_id}; to look at it "
        f"from another shell:\n{g.export_lines()}")
    stop = {"sig": None}

    def on_signal(sig, frame):
        stop["sig"] = sig
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.time()
    status = 0
    failed = []
    try:
        g.sim.start()
        for p in g.segments:
            p.start()
        g.write_state("starting")
        t_running = None
        while stop["sig"] is None:
            time.sleep(0.05)
            if t_running is None and (out / "started.json").exists():
                t_running = time.time()
                g.write_state("running")
                say(f"graph complete after {t_running - t0:.1f} s: running")
            rc = g.sim.poll()
            if rc is not None:
                if rc != 0:
                    failed.append(f"beam_simulator exited with status {rc}: {g.sim.log_tail(3)}")
                break
            for p in g.segments:
                rc = p.poll()
                if rc is None or p.signalled:
                    continue
                p.failures.append(rc)
                if t_running is None and rc == 2:
                    failed.append(f"{p.name} refused to start: {p.log_tail(1)}")
                    stop["sig"] = "refused"
                    break
                if args.respawn:
                    say(f"{p.name} exited with status {rc}: respawning")
                    p.start()
                    g.write_state("running" if t_running else "starting")
                else:
                    say(f"{p.name} exited with status {rc}")
                    p.popen = None
            if args.wall_timeout and time.time() - t0 > args.wall_timeout:
                say(f"wall timeout of {args.wall_timeout} s: stopping")
                break
    finally:
        hung = stop_all([g.sim] + g.segments, log=say)
        removed = clean_shm(shm_before)
        g.write_state("stopped")
    # The stop handlers stay until the summary is written: a Ctrl-C that comes while the graph
    # is already stopping must not kill the spawner before summary.json exists.
    try:
        return _finish(args, spec, gains, out, g, stop, say, t0=t0, hung=hung, removed=removed, failed=failed,
                       status=status)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _finish(args, spec, gains, out, g, stop, say, *, t0, hung, removed, failed, status) -> int:
    """After the stop: collect the failures, summarise the run, return the exit status."""
    for p in g.segments:
        if p.failures:
            failed.append(f"{p.name} died {len(p.failures)} time(s) (exit status {p.failures})")
    if g.sim.popen and g.sim.popen.returncode not in (0, None) and g.sim.popen.returncode != -signal.SIGINT:
        if not any(f.startswith("beam_simulator") for f in failed):
            failed.append(f"beam_simulator ended with status {g.sim.popen.returncode}")
    for p in g.procs:
        if p.popen and p.popen.returncode not in (0, None) and not p.failures and p is not g.sim:
            failed.append(f"{p.name} ended with status {p.popen.returncode} at stop")
    if stop["sig"] == "refused":
        for f in failed:
            print(f"error: {f}", file=sys.stderr)
        return 2
    summary = None
    if (out / "run.npz").exists():
        summary = summarise(out, spec, gains, args, t_spawn=t0, hung=hung, shm_removed=removed, failed=failed,
                            plot=not args.no_plot)
        print(summary["text"], flush=True)
    else:
        print("error: the simulator wrote no run.npz (see logs)", file=sys.stderr)
        status = 1
    for f in failed:
        print(f"error: {f}", file=sys.stderr)
    if failed:
        status = 1
    if stop["sig"] in (signal.SIGINT, signal.SIGTERM):
        say(f"stopped by signal {stop['sig']}")
    return status


def main(argv=None) -> int:
    try:
        return run(argv)
    except SoftArmError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
