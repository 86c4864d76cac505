"""The run of one host's graph: start the processes, watch them until the run ends, stop them.

:func:`run_graph` is the whole run (from the checked settings to the exit status); its steps are
the methods of :class:`GraphRun`: :meth:`~GraphRun.start`, one pass of the watch loop
(:meth:`~GraphRun.watch`, every 50 ms) and :meth:`~GraphRun.stop`. What the run saw (failures,
injected kills, respawns, the processes' own ends) is kept in a :class:`RunRecord` for
:func:`spawner.finish.finish`.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

from common.pythonpath import child_pythonpath
from spawner import ROOT
from spawner.finish import HOST_LOST, RUN_ABORTED, RUN_FINISHED, finish, sim_status
from spawner.processes import Graph
from spawner.preflight import prepare_out
from spawner.supervise import ShmTracker, stop_all
from spawner.supervise import check_rt_priority
from spawner.tls import start_listen_check

__all__ = ["run_graph", "GraphRun", "RunRecord", "SHM_LOOK_S"]

SHM_LOOK_S = 0.25        # s between two looks at a child's /dev/shm files once the graph runs
POLL_S = 0.05            # s between two passes of the watch loop


@dataclasses.dataclass
class RunRecord:
    """What a run saw, for its summary."""

    t0: float                                         #: wall time of the start, s
    stop: object = None       #: what ended the watch: None, the signal number, or "refused"
    failed: list = dataclasses.field(default_factory=list)     #: one line per failure
    injected: list = dataclasses.field(default_factory=list)   #: the kills done (``--kill``)
    respawned: list = dataclasses.field(default_factory=list)  #: segments restarted (``--respawn``)
    deaths: list = dataclasses.field(default_factory=list)     #: unrequested segment deaths (segment, exit status)
    run_ends: dict = dataclasses.field(default_factory=dict)   #: process -> (status, line): the run ended for it
    hung: list = dataclasses.field(default_factory=list)       #: processes that needed SIGKILL at the stop
    removed: list = dataclasses.field(default_factory=list)    #: own /dev/shm files removed
    status: int = 0


def run_graph(settings, spec, gains, gain_digest: str, say, progress=None) -> int:
    """Run this host's graph and return the spawner's exit status (0, 1; 2 for a refused start).

    ``say`` prints one line; ``progress`` is the live :class:`spawner.progress.Progress` line (None
    when stdout is not a terminal).
    """
    prepare_out(settings.out, settings.overwrite)
    g = Graph(settings, spec, gains, log=say, gain_digest=gain_digest)
    s = settings
    where = f", host {s.host.name} ({s.host.address}) of plan {s.plan_path}" if s.plan is not None else ""
    say(f"# graph of {spec.n} segments, {s.mode}, {s.layout}, domain {s.domain_id}{where}; to look at it "
        f"from another shell:\n{g.export_lines()}")
    run = GraphRun(settings, g, say, progress)
    old = {sig: signal.signal(sig, run.on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    # The stop handlers stay until the summary is written: a Ctrl-C that comes while the graph
    # is already stopping must not kill the spawner before summary.json exists.
    try:
        try:
            run.start()
            while run.record.stop is None and run.watch():
                pass
        finally:
            run.stop()
        if progress is not None:
            progress.clear()
        return finish(settings, spec, gains, g, run.record, say, gain_digest=gain_digest)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


class GraphRun:
    """One run of a built :class:`~spawner.processes.Graph`: its start, the watch loop's passes, its stop."""

    def __init__(self, settings, graph, say, progress=None):
        self.settings, self.g, self.say, self.progress = settings, graph, say, progress
        self.record = RunRecord(t0=time.time())
        self.shm = ShmTracker()
        self.watch_proc = None   # the clock watch (--kill, --kick-at)
        self.cli_daemon = None   # the `ros2 daemon` this run started (settings.cli_daemon), stopped with it
        self._daemon_said = False
        self.t_running = None    # wall time the graph was complete
        self.bridge_url = None
        self._shm_next = []      # pids still to look at in this round (after the graph is complete)
        self._shm_at = 0.0

    def on_signal(self, sig, frame):
        self.record.stop = sig

    # -- start ----------------------------------------------------------------------------
    def start(self) -> None:
        """Start the processes: discovery server, recorder (first: the others wait for its readers),
        bridge, simulator, segments, then the clock watch (before step 0, so it sees /clock from 0)."""
        g = self.g
        if self.settings.rt_priority is not None:
            self._real_time_priority()
        if g.discovery_server is not None:
            g.discovery_server.start()
            time.sleep(0.3)          # its port open before the first client looks for it
        if g.recorder is not None:
            g.recorder.start()
        if g.bridge is not None:
            g.bridge.start()
        if g.sim is not None:
            g.sim.start()
        for p in g.segments:
            p.start()
        self.watch_proc = g.start_clock_watch()
        start_listen_check(g, self.record.failed, self.say)
        g.write_state("starting")

    def _real_time_priority(self) -> None:
        g, prio = self.g, self.settings.rt_priority
        why = check_rt_priority(prio)
        if why:
            print(f"warning: --rt-priority {prio}: {why}; running at normal priority", file=sys.stderr, flush=True)
            return
        for p in ([g.sim] if g.sim is not None else []) + g.segments:
            p.sched = ("fifo", prio)
        if g.recorder is not None:
            g.recorder.sched = ("nice", 10)
        os.nice(10)          # the spawner too: below the loop

    # -- the watch loop -------------------------------------------------------------------
    def watch(self) -> bool:
        """One pass of the watch loop; False when the run is over for this host."""
        time.sleep(POLL_S)
        self._look_at_shm()
        if not self._watch_bridge():
            return False
        if self.progress is not None and self.t_running is not None:
            self.progress.show(self.g.out / "progress.json")
        self._watch_start()
        self._watch_cli_daemon()
        self._inject_kills()
        if not self._watch_simulator():
            return False
        self._watch_discovery_server()
        self._watch_segments()
        self._watch_recorder()
        g, s = self.g, self.settings
        ended = g.segments + ([g.recorder] if g.recorder is not None else [])
        if g.sim is None and ended and all(p.poll() is not None or p.popen is None for p in ended):
            return False                 # a host without the simulator: every process has ended
        if s.wall_timeout and time.time() - self.record.t0 > s.wall_timeout:
            self.say(f"wall timeout of {s.wall_timeout} s: stopping")
            return False
        return True

    def _look_at_shm(self) -> None:
        # Which /dev/shm files are ours: what our processes map (the directory is shared).
        # Every child is looked at once a second until the graph is complete; then, as one
        # look costs the loop ~1 ms, one child every 0.25 s in turn (a participant made late,
        # e.g. a respawn, is still seen), and every child before a deliberate kill and at the stop.
        now = time.monotonic()
        if self.t_running is None and now - self._shm_at >= 1.0:
            self._shm_at = now
            self.shm.watch(self._pids())
        elif self.t_running is not None and now - self._shm_at >= SHM_LOOK_S:
            self._shm_at = now
            if not self._shm_next:
                self._shm_next = self._pids()
            if self._shm_next:
                self.shm.watch([self._shm_next.pop()])

    def _watch_bridge(self) -> bool:
        """The bridge's URL once it listens; its exit. False if it refused to start (the run stops)."""
        b = self.g.bridge
        if b is None:
            return True
        if self.bridge_url is None and self.g.bridge_url() is not None:
            self.bridge_url = self.g.bridge_url()
            self.say(f"foxglove: {self.bridge_url} (subprotocol foxglove.sdk.v1)")
        if b.popen is not None and not b.signalled:
            rc = b.poll()
            if rc is not None:
                b.failures.append(rc)
                if rc == 2 and self.t_running is None:      # reported once, as the error line at the end
                    self.record.failed.append(f"foxglove_bridge refused to start: {b.log_tail(1)}")
                    self.record.stop = "refused"
                    return False
                self.say(f"foxglove_bridge exited with status {rc}: {b.log_tail(1)}")
                b.popen = None
        return True

    def _watch_start(self) -> None:
        """The graph is complete when the simulator has written started.json."""
        g = self.g
        if self.t_running is None and g.sim is not None and (g.out / "started.json").exists():
            self.t_running = time.time()
            g.write_state("running")
            self.say(f"graph complete after {self.t_running - self.record.t0:.1f} s: running")
            if self.settings.cli_daemon:
                self.cli_daemon = _cli_daemon(g, "start")

    def _watch_cli_daemon(self) -> None:
        """Say once whether the daemon of this run is ready (when ``python -m ros2lite.daemon ready``
        has returned: the daemon's view of the graph has settled, so a listing answers at once)."""
        p = self.cli_daemon
        if p is None or self._daemon_said or p.poll() is None:
            return
        self._daemon_said = True
        if p.returncode == 0:
            self.say("ros2 daemon started for the export lines above (stopped with the run; --no-daemon: none)")
        else:
            print(f"warning: the ros2 daemon of the export lines did not start or did not settle (python -m "
                  f"ros2lite.daemon ready: exit status {p.returncode}); a first ros2 listing waits for discovery",
                  file=sys.stderr, flush=True)

    def _inject_kills(self) -> None:
        """``--kill SEG@T``: SIGKILL the segment's process at the instant the clock watch reports."""
        if self.watch_proc is None:
            return
        for t_at, t_sim in self.watch_proc.new_instants():
            for seg in [sg for tk, sg in self.settings.kills if tk == t_at]:
                p = self.g.segment_proc(seg)
                if p is not None and p.poll() is None:
                    self.shm.watch([p.pid])       # its shared-memory files, before they are orphaned
                    p.injected = True
                    os.killpg(p.pid, signal.SIGKILL)
                    self.record.injected.append({"segment": seg, "planned_s": t_at, "sim_time_s": t_sim})
                    self.say(f"{p.name} killed at sim time {t_sim:.2f} s (--kill {seg}@{t_at:g})")

    def _watch_simulator(self) -> bool:
        """False once the simulator has exited (the run is over); a bad exit is a failure."""
        sim = self.g.sim
        rc = sim.poll() if sim is not None else None
        if rc is None:
            return True
        if rc != 0:
            st = sim_status(self.g.out)
            self.record.failed.append(f"beam_simulator: {st}" if st and st.startswith("diverged")
                                      else f"beam_simulator exited with status {rc}: {sim.log_tail(3)}")
        return False

    def _watch_discovery_server(self) -> None:
        ds = self.g.discovery_server
        if ds is not None and ds.poll() is not None and not ds.signalled:
            self.record.failed.append(f"fast-discovery-server exited with status {ds.poll()}: {ds.log_tail(1)}")
            ds.popen = None

    def _watch_segments(self) -> None:
        """A segment process that exited: its run's end, a refusal (the run stops), a respawn or a death."""
        g, rec = self.g, self.record
        for p in g.segments:
            rc = p.poll()
            if rc is None or p.signalled or p in rec.run_ends:
                continue
            if getattr(p, "injected", False):
                p.popen = None           # killed on purpose: not a failure
                continue
            if rc in (RUN_FINISHED, RUN_ABORTED, HOST_LOST):
                # The run ended for this process (finished, aborted, or its simulator host lost).
                rec.run_ends[p] = (rc, p.log_tail(1).split("]: ")[-1].strip())
                continue
            p.failures.append(rc)
            if self.t_running is None and rc == 2:
                rec.failed.append(f"{p.name} refused to start: {p.log_tail(1)}")
                rec.stop = "refused"
                return
            if self.settings.per_segment:
                rec.deaths.append({"segment": g.my_segments[g.segments.index(p)], "exit_status": rc})
            if self.settings.respawn:
                self.say(f"{p.name} exited with status {rc}: respawning")
                if self.settings.per_segment:
                    rec.respawned.append(g.my_segments[g.segments.index(p)])
                p.start()
                g.write_state("running" if self.t_running else "starting")
            else:
                self.say(f"{p.name} exited with status {rc}")
                p.popen = None

    def _watch_recorder(self) -> None:
        r, rec = self.g.recorder, self.record
        if r is None or r.poll() is None or r in rec.run_ends:
            return
        rc = r.poll()
        if rc in (RUN_FINISHED, RUN_ABORTED, HOST_LOST):
            rec.run_ends[r] = (rc, r.log_tail(2).splitlines()[0].split("]: ")[-1].strip())
        elif not r.signalled:
            rec.failed.append(f"recorder exited with status {rc}: {r.log_tail(1)}")
            r.popen = None

    # -- stop -----------------------------------------------------------------------------
    def stop(self) -> None:
        """Stop every process (the recorder, then the discovery server last), remove our /dev/shm files."""
        g, rec, say = self.g, self.record, self.say
        self.shm.watch(self._pids())
        if g.recorder is not None and g.recorder.poll() is None and g.sim is not None and g.sim.poll() is not None:
            # The recorder closes the bag by itself once the run state says the run has ended.
            t_rec = time.monotonic() + 15.0
            while g.recorder.poll() is None and time.monotonic() < t_rec:
                time.sleep(0.05)
        # The recorder stops last, so that it takes what the others sent up to their end.
        rec.hung = stop_all([p for p in g.procs if p is not g.discovery_server and p is not g.recorder]
                            + ([self.watch_proc.proc] if self.watch_proc is not None else []), log=say)
        if g.recorder is not None:
            rec.hung += stop_all([g.recorder], log=say)
        if g.discovery_server is not None:
            rec.hung += stop_all([g.discovery_server], log=say)
        rec.removed = self.shm.clean()
        g.write_state("stopped")
        if self.cli_daemon is not None:
            if self.cli_daemon.poll() is None:
                # its start still under way (a short run): ended first, so that it cannot start a
                # daemon after the stop below
                self.cli_daemon.kill()
                self.cli_daemon.wait()
            _cli_daemon(g, "stop", wait=True)

    def _pids(self) -> list:
        """The processes of this host that are running now."""
        procs = self.g.procs + ([self.watch_proc.proc] if self.watch_proc is not None else [])
        return [p.pid for p in procs if p.popen is not None and p.poll() is None]


def _cli_daemon(g, verb: str, wait: bool = False):
    """Start (``verb`` "start") or stop the ``ros2`` daemon of the printed export lines' environment.

    A run someone watches (``--duration 0``, a terminal, or ``--daemon``:
    :func:`spawner.settings.daemon_wanted`) gets its daemon as soon as the graph is complete, so
    that it has discovered the graph by the time a second shell asks (a fresh ``ros2`` process
    must wait for discovery to settle, 3.5 s at least, docs/CLI.md); it is stopped with the run.
    The start is ``python -m ros2lite.daemon ready``: it returns once the daemon's view has settled,
    and only then does the spawner say that the daemon runs.
    """
    env = dict(os.environ, **g.tools_env)
    env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
    cmd = ["ros2lite.daemon", "ready"] if verb == "start" else ["ros2lite", "daemon", verb]
    p = subprocess.Popen([sys.executable, "-m", *cmd], cwd=ROOT, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    if wait:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
    return p
