"""After the stop: the run's failures collected, its summary written and printed, its exit status.

:func:`finish` writes ``summary.json`` (:func:`spawner.summary.summarise`, or a short one for a
refused start or a run without ``run.npz``), on a host of a plan ``host_summary.json``, and the
run directory's output marker; it returns 0, 1 (a node failed, the arm diverged, a host was
lost) or 2 (a refused start).
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

from common.atomic import write_json_atomic
from common.outputs import write_marker
from spawner import SPAWN_TOOL
from spawner.preflight import run_id
from spawner.summary import summarise

__all__ = ["finish", "sim_status", "RUN_FINISHED", "RUN_ABORTED", "HOST_LOST"]

#: Segment node exit statuses that end a run on purpose (``soft_arm.segment_node``).
RUN_FINISHED, RUN_ABORTED, HOST_LOST = 0, 4, 5


def finish(settings, spec, gains, g, rec, say, *, gain_digest: str = "") -> int:
    """Collect the failures of the stopped graph ``g``, summarise the run ``rec``
    (:class:`spawner.runloop.RunRecord`), return the exit status."""
    failed = rec.failed
    _collect_failures(g, rec)
    out = settings.out
    if rec.stop == "refused":
        write_json_atomic(out / "summary.json", {"status": "refused", "reason": failed[0] if failed else "",
                                                 "failed": failed, "n": spec.n})
        write_marker(out, SPAWN_TOOL)
        for f in failed:
            print(f"error: {f}", file=sys.stderr)
        return 2
    if g.sim is None:
        return _finish_segments_host(settings, g, rec, say, gain_digest)
    status = rec.status
    if (out / "run.npz").exists():
        summary = summarise(out, spec, gains, settings, t_spawn=rec.t0, hung=rec.hung, shm_removed=rec.removed,
                            failed=failed, plot=settings.plot, injected=rec.injected, respawned=rec.respawned,
                            deaths=rec.deaths)
        print(summary["text"], flush=True)
        for key in ("realtime_warning", "latency_warning"):
            if summary.get(key):      # on stderr: seen also when stdout goes to a pipe or a file
                print(summary[key], file=sys.stderr, flush=True)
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
    if settings.plan is not None:
        _host_summary(settings, g, rec, status, gain_digest)
    write_marker(out, SPAWN_TOOL)
    if rec.stop in (signal.SIGINT, signal.SIGTERM):
        say(f"stopped by signal {rec.stop}")
    return status


def _collect_failures(g, rec) -> None:
    """The failures only the stopped processes tell: deaths, the bridge's and the simulator's exits."""
    failed = rec.failed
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
        if (p.popen and p.popen.returncode not in (0, None) and not p.failures and p is not g.sim
                and p not in rec.run_ends):
            failed.append(f"{p.name} ended with status {p.popen.returncode} at stop")


def _finish_segments_host(settings, g, rec, say, gain_digest) -> int:
    """A host without the simulator: its result is how the run ended for its processes."""
    status, failed = rec.status, rec.failed
    lost = sorted({line for rc, line in rec.run_ends.values() if rc == HOST_LOST})
    aborted = sorted({line for rc, line in rec.run_ends.values() if rc == RUN_ABORTED})
    if lost:
        print("error: simulator host lost", file=sys.stderr, flush=True)
        status = 1
    elif aborted:
        print(f"error: {aborted[0]}", file=sys.stderr, flush=True)
        status = 1
    elif rec.stop is None and not failed and rec.run_ends:
        say(f"host {settings.host.name}: {next(iter(rec.run_ends.values()))[1]}")
    if failed:
        status = 1
    for f in failed:
        print(f"error: {f}", file=sys.stderr)
    _host_summary(settings, g, rec, status, gain_digest)
    write_marker(settings.out, SPAWN_TOOL)
    return status


def _host_summary(settings, g, rec, status: int, gain_digest: str) -> None:
    """``host_summary.json``: what this host of a plan ran and how it ended."""
    h, plan = settings.host, settings.plan
    write_json_atomic(settings.out / "host_summary.json", {
        "host": h.name, "address": h.address, "plan": str(settings.plan_path), "run_id": run_id(settings),
        "simulator": h.simulator, "recorder": h.recorder, "segments": list(h.segments), "status": status,
        "run_end": sorted({line for _, line in rec.run_ends.values()}), "failed": list(rec.failed),
        "exit_statuses": {p.name: (p.popen.returncode if p.popen else None) for p in g.procs},
        "wall_time_s": time.time() - rec.t0, "hung_at_stop": list(rec.hung), "shm_files_removed": len(rec.removed),
        "gain_digest": gain_digest, "discovery": plan.discovery.mode, "security": plan.security})


def sim_status(out: Path):
    """The simulator's own account of the run (``run_status`` of simulator.json), or None."""
    try:
        return json.loads((out / "simulator.json").read_text()).get("run_status")
    except (OSError, ValueError, AttributeError):
        return None
