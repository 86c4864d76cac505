"""``summary.json`` of a run: read run.npz and the counters, compare with the offline loop."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from arm.degraded import ROW_CODES
from arm.segment import RESULT_KEYS, result_of_stats, result_of_status
from common.atomic import write_json_atomic
from spawner.faults import event_text, run_events
from spawner.plot import plot_response
from spawner.realtime import latency_warning, realtime_warning
from spawner.replay import offline_replay

__all__ = ["summarise", "outages", "segment_results", "rogue_publishers"]


def _rel_dev(x, ref) -> float:
    """max |x - ref| / max |ref| (nan when ref is zero)."""
    scale = float(np.max(np.abs(ref)))
    return float(np.max(np.abs(x - ref))) / scale if scale > 0 else float("nan")


def _counts(d):
    return int(sum(d.values())) if d else 0


def outages(rows, dt: float, min_steps: int = 2) -> list:
    """Intervals in which a segment's command did not arrive in time (row code ``zero``).

    Parameters
    ----------
    rows : ndarray, shape (K, N)
        ``run.npz`` ``rows`` (``arm.degraded.ROW_CODES``).
    dt : float
        Control period, s.
    min_steps : int
        Shorter runs of zeros (a single late step) are not an outage.

    Returns
    -------
    list of dict
        ``segment`` (1-based), ``lost_at_s`` (sim time of the first zeroed step), ``back_at_s``
        (of the first step with its command again; None if it never came back), ``steps``.
    """
    zero = np.asarray(rows) == ROW_CODES["zero"]
    found = []
    for j in range(zero.shape[1]):
        col = np.concatenate([[False], zero[:, j], [False]])
        edges = np.flatnonzero(np.diff(col.astype(np.int8)))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= min_steps:
                found.append({"segment": j + 1, "lost_at_s": round(float(a * dt), 9),
                              "back_at_s": round(float(b * dt), 9) if b < zero.shape[0] else None,
                              "steps": int(b - a)})
    return sorted(found, key=lambda o: (o["lost_at_s"], o["segment"]))


def segment_results(n: int, seg_stats, statuses, plan=None) -> dict:
    """Every segment's results: from its stats file when this host has it, else its last status.

    Parameters
    ----------
    n : int
        Number of segments.
    seg_stats : list of dict
        The stats files present on this host (``SegmentCore.stats``).
    statuses : dict
        ``simulator.json`` ``segment_status``: segment (str) -> the newest ``/diagnostics`` status
        the simulator received from it (``values``, ``final``, ...).
    plan : spawner.plan.Plan, optional
        Names each segment's host.

    Returns
    -------
    dict
        segment (str, 1-based) -> ``source`` (``stats`` | ``diagnostics`` | ``none``), ``final``
        (a status: the one sent at the segment's end; null otherwise), ``host`` (with a plan) and
        the counters of ``arm.segment.RESULT_KEYS`` (null when not known).
    """
    by_seg = {int(st["segment"]): st for st in seg_stats if isinstance(st.get("segment"), int)}
    host_of = {i: h.name for h in plan.hosts for i in h.segments} if plan is not None else {}
    out = {}
    for i in range(1, n + 1):
        st = (statuses or {}).get(str(i))
        if i in by_seg:
            r = {"source": "stats", "final": None, **result_of_stats(by_seg[i])}
        elif isinstance(st, dict) and isinstance(st.get("values"), dict):
            r = {"source": "diagnostics", "final": bool(st.get("final")), **result_of_status(st["values"])}
        else:
            r = {"source": "none", "final": None, **{k: None for k in RESULT_KEYS}}
        if plan is not None:
            r["host"] = host_of.get(i)
        out[str(i)] = r
    return out


def rogue_publishers(sim: dict, seg_stats) -> list:
    """The rogues the simulator (``simulator.json``) and the segments (stats files) saw: one per topic
    and GID, with the earliest ``first_seen_s`` (two neighbours see the same state topic)."""
    found = {}
    for r in list(sim.get("rogues", [])) + [r for st in seg_stats for r in st.get("rogues", [])]:
        try:
            key = (str(r["topic"]), str(r["gid"]))
        except (KeyError, TypeError):
            continue
        rec = {"topic": key[0], "gid": key[1], "node": str(r.get("node", "")),
               "first_seen_s": r.get("first_seen_s"), "action": str(r.get("action", ""))}
        old = found.get(key)
        t_new, t_old = rec["first_seen_s"], None if old is None else old["first_seen_s"]
        if old is None or (t_new is not None and (t_old is None or t_new < t_old)):
            found[key] = rec
    return sorted(found.values(), key=lambda r: (r["first_seen_s"] is None, r["first_seen_s"] or 0.0, r["topic"]))


def cpu_per_step(steps: int, sim: dict, seg_stats, out) -> dict:
    """CPU time per step (ms) of the simulator, the segment processes (median, max) and the recorder,
    from each process's own CPU clock over the run (``cpu_s`` of its results); None where not known."""
    def per(v):
        return None if v is None or not steps else float(v) / steps * 1e3
    segs = [v for v in (per(st.get("cpu_s")) for st in seg_stats) if v is not None]   # none at 0 steps
    try:
        rec = json.loads((Path(out) / "recorder.json").read_text()).get("cpu_s")
    except (OSError, ValueError, AttributeError):
        rec = None
    # One process hosts all segments with --layout one-process: every stats file holds its CPU.
    pids = {st.get("pid") for st in seg_stats if st.get("cpu_s") is not None}
    return {"simulator": per(sim.get("cpu_s")), "segments_median": float(np.median(segs)) if segs else None,
            "segments_max": max(segs) if segs else None, "segment_processes": len(pids), "recorder": per(rec)}


@dataclasses.dataclass(frozen=True)
class _Run:
    """What the graph left in the run directory ``out``: run.npz, simulator.json, the stats files."""

    out: Path
    #: ``run.npz`` (lazy: a key is read where it is used).
    z: object
    #: Sim time (s), states ``[w, w_dot]`` (m, m/s) and commands (m/s^2) of ``run.npz``.
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    #: ``simulator.json``.
    sim: dict
    #: The segments' stats files present on this host (``SegmentCore.stats``), those that parse.
    seg_stats: list

    @property
    def steps(self) -> int:
        return self.u.shape[0]

    @property
    def dt(self) -> float:
        return float(self.z["dt"])

    @property
    def diverged(self) -> bool:
        return str(self.sim.get("run_status", "")).startswith("diverged")

    def npz(self, key):
        """``run.npz[key]``, None when the run did not write it."""
        return self.z[key] if key in self.z.files else None


def _read_run(out: Path) -> _Run:
    """Read run.npz, simulator.json and the stats files (one that does not parse is skipped)."""
    z = np.load(out / "run.npz")
    sim = json.loads((out / "simulator.json").read_text())
    seg_stats = []
    for f in sorted((out / "stats").glob("*.json")):
        try:
            seg_stats.append(json.loads(f.read_text()))
        except (OSError, ValueError):
            pass
    return _Run(out, z, z["t"], z["x"], z["u"], sim, seg_stats)


def _header(run: _Run, spec, gains, settings, failed) -> dict:
    """How the run ended and what it was (N, mode, layout, length, gains, model)."""
    run_status = run.sim.get("run_status", "completed")
    return {"status": "failed" if failed and run_status == "completed" else run_status,
            "reason": "" if not failed or failed[0] == f"beam_simulator: {run_status}" else failed[0],
            "n": spec.n, "mode": settings.mode, "layout": settings.layout, "steps": int(run.steps),
            "sim_time_s": float(run.steps * run.z["dt"]),
            "dt_s": run.dt, "gains_dir": str(gains.path), "model_hash": spec.hash,
            # the arm the run simulated (simulator.json), and the model the gains were designed on
            "plant": run.sim.get("plant"), "gains_bc": spec.bc}


def _replays(run: _Run, spec, gains, reconfigure: bool):
    """The offline loops of the run: ``(X_off, X_ideal)``, each of shape (steps + 1, 2N).

    ``X_ideal`` is the zero-latency loop from the run's initial condition, events, rows and plant.
    In lockstep ``X_off`` is the same loop; in real time it is the run against its plant under the
    commands it applied, each from its switch time (what latency changed is ``X_ideal`` - run).
    """
    z, steps = run.z, run.steps
    replay = dict(rows=run.npz("rows"), fallback=gains.fallback if reconfigure else None, plant=run.npz("plant"))
    X_off = X_ideal = offline_replay(spec, gains.K, run.dt, steps, z["x0"], z["events"], **replay)
    if "switch" in z.files:
        X_off = offline_replay(spec, gains.K, run.dt, steps, z["x0"], z["events"], **replay,
                               switch=z["switch"], applied=run.u, states=run.x)
    return X_off, X_ideal


def _command_latency(run: _Run, spec, gains, X_ideal) -> dict:
    """Real time: the commands' arrival after the tick, the latency the nominal loop tolerates and the
    deviation from the zero-latency loop."""
    from synthesis.latency import design_latency  # scipy (expm): real-time runs only
    s = {"rel_dev_ideal": _rel_dev(run.x[: run.steps + 1], X_ideal)}
    arr = run.z["arrival"][np.isfinite(run.z["arrival"])]
    s["command_latency_ms_median"] = float(np.median(arr) * 1e3) if arr.size else None
    s["command_latency_ms_p99"] = float(np.percentile(arr, 99) * 1e3) if arr.size else None
    tol = design_latency(spec, gains.K, 1.0 / run.dt)
    s["command_latency_tolerated_ms"] = tol["tau_max_s"] * 1e3
    return s


def _deviation_offline(run: _Run, X_off) -> dict:
    """max |x - X_off| (m) and the same over max |X_off|."""
    scale = float(np.max(np.abs(X_off)))
    dev = float(np.max(np.abs(run.x[: run.steps + 1] - X_off)))
    return {"max_abs_dev_offline": dev, "rel_dev_offline": dev / scale if scale > 0 else float("nan")}


def _settling(run: _Run, X_ideal, n: int) -> dict:
    """The tip's settling in the run and in the offline loop, and max |u| (m/s^2)."""
    from sim.simulate import finite_max_abs, settling  # scipy: loaded only where used
    t, steps, diverged = run.t[: run.steps + 1], run.steps, run.diverged
    s = dict(settling(t, run.x[: steps + 1, n - 1], unstable=diverged))
    st_off = settling(t, X_ideal[:, n - 1], unstable=diverged or finite_max_abs(X_ideal) is None)
    s["tip_settling_offline_s"] = st_off["tip_settling_s"]
    s["settling_status_offline"] = st_off["settling_status"]
    s["max_abs_u"] = finite_max_abs(run.u)
    return s


def _step_rates(run: _Run) -> dict:
    """The wall time from the sensors' publication to the step's result (ms) and the steps per second."""
    steps = run.steps
    pub, res = run.z["pub_wall"], run.z["res_wall"]
    lat = res[:steps] - pub[:steps]     # nan for real-time overrun steps (no sensors published)
    lat = lat[np.isfinite(lat)]
    span = res[steps - 1] - pub[0]
    return {"step_latency_ms_median": float(np.median(lat) * 1e3) if lat.size else None,
            "step_latency_ms_p99": float(np.percentile(lat, 99) * 1e3) if lat.size else None,
            "steps_per_s": float(steps / span) if span > 0 else float("nan")}


def _counters(run: _Run, t_spawn: float) -> dict:
    """The simulator's and the segments' counters: start time, late and missing, deaths, outages, drops."""
    sim, seg_stats = run.sim, run.seg_stats
    s = {}
    if sim.get("t_first_step_wall"):
        s["time_to_first_step_s"] = float(sim["t_first_step_wall"] - t_spawn)
    s["late_periods"] = sim.get("late_periods", 0)
    s["missing_periods"] = sim.get("missing_periods", 0)
    s["late_commands"] = _counts(sim.get("late", {}))
    s["missing_commands"] = _counts(sim.get("missing", {}))
    s["overruns"] = int(sim.get("overruns", 0))
    s["late_neighbour_steps"] = int(sum(st.get("late_neighbour_steps", 0) for st in seg_stats))
    s["segments_declared_dead"] = sorted(int(k) for k in sim.get("deaths", {}))
    run_rows = run.npz("rows")
    s["segment_outages"] = outages(run_rows, run.dt) if run_rows is not None and run.steps else []
    s["segments_lost"] = sorted({o["segment"] for o in s["segment_outages"]})
    s["dropped_at_simulator"] = {**sim.get("dropped", {}),
                                 **{f"malformed_{k}": v for k, v in sim.get("malformed", {}).items()}}
    drops, mal = {}, {}
    for st in seg_stats:
        for k, v in st.get("dropped", {}).items():
            drops[k] = drops.get(k, 0) + v
        for k, v in st.get("malformed", {}).items():
            mal[k] = mal.get(k, 0) + v
    s["dropped_at_segments"] = drops
    s["malformed_at_segments"] = mal
    return s


def _segments(run: _Run, n: int, gains, settings, injected) -> dict:
    """Every segment's results and their totals (saturation, modes), CPU per step and the rogues."""
    seg_stats = run.seg_stats
    # Every segment, also those of other hosts (their last /diagnostics status).
    res = segment_results(n, seg_stats, run.sim.get("segment_status", {}), settings.plan)
    s = {"segment_results": res}
    s["saturated_steps"] = int(sum(r["saturated"] or 0 for r in res.values()))
    s["reconfigure"] = settings.reconfigure and gains.fallback is not None
    s["fallback_rows"] = gains.fallback is not None
    s["mode_switches"] = int(sum(r["switches"] or 0 for r in res.values()))
    s["injected_kills"] = list(injected)
    s["segments_off_nominal_at_end"] = sorted(int(i) for i, r in res.items() if r["mode"] not in ("nominal", None))
    s["segments_without_results"] = sorted(int(i) for i, r in res.items() if r["source"] == "none")
    s["steps_with_dropped_neighbour_terms"] = int(sum(st.get("steps_with_dropped_terms", 0) for st in seg_stats))
    s["segment_stats_files"] = len(seg_stats)
    s["cpu_ms_per_step"] = cpu_per_step(run.steps, run.sim, seg_stats, run.out)
    s["rogue_publishers"] = rogue_publishers(run.sim, seg_stats)
    s["rogue_count"] = len(s["rogue_publishers"])
    return s


def _events(run: _Run, n: int, injected, respawned, segment_outages, deaths=()) -> list:
    """The run's events (kicks, kills, deaths, respawns, outages, divergence; ``spawner.faults.run_events``)."""
    if not run.steps:
        return []
    steps = run.steps
    return run_events(run.z["events"], run.dt, run.t[: steps + 1], run.x[: steps + 1, n - 1], injected=injected,
                      respawned=respawned, outages=segment_outages, diverged=run.diverged, deaths=deaths)


def _bag_and_hosts(out: Path, settings) -> dict:
    """Where the bag is and the recorder's counts; with a plan, its path and hosts."""
    s = {"bag": str(out / "bag") if (out / "bag" / "metadata.yaml").exists() else None,
         "bag_messages": 0}          # the recorder's count (recorder.json) when this host has it
    try:
        rec = json.loads((out / "recorder.json").read_text())
    except (OSError, ValueError):
        rec = None
    plan = settings.plan
    if rec is not None:
        s["bag_messages"] = rec.get("bag_messages", 0)
        s["recorder_gaps"] = rec.get("total_gaps")
        s["recorder_gaps_by_topic"] = rec.get("gaps", {})
    elif plan is not None and settings.bag:
        # The bag is on the recorder's host, in the directory its spawner was given.
        s["bag"] = f"on host {plan.recorder_host.name} ({plan.recorder_host.address}): <its --out>/bag"
        s["recorder_gaps"] = None
    if plan is not None:
        s["plan"] = str(settings.plan_path)
        s["hosts"] = {h.name: {"address": h.address, "segments": list(h.segments), "simulator": h.simulator,
                               "recorder": h.recorder} for h in plan.hosts}
    return s


def _plant_text(s: dict) -> str:
    """The summary's line for a run on the Cosserat rod (none on the linear plant the gains were designed on)."""
    p = s.get("plant") or {}
    if p.get("kind") != "cosserat":
        return ""
    env = p.get("environment") or {}
    where = ("vacuum" if not any(env.get("gravity") or ()) and not env.get("fluid_density") else
             f"gravity {tuple(env.get('gravity'))} m/s^2, fluid {env.get('fluid_density'):g} kg/m^3, "
             f"C_a {env.get('added_mass'):g}, C_d {env.get('drag'):g}")
    return (f"  plant: Cosserat rod, clamped-free ({p.get('elements')} elements, G {p.get('shear_modulus'):.4g} Pa, "
            f"{where}; from {p.get('initial_condition')}"
            + ("" if p.get("amplitude") is None else f" {p.get('amplitude'):g} m")
            + f"); gains designed on the linear model bc={s.get('gains_bc')}\n")


def _text(s: dict, settings, out: Path) -> str:
    """The lines the spawner prints at the end of a run (the real-time warning goes to stderr)."""
    from sim.simulate import settling_text  # scipy: loaded only where used

    def f(key, fmt=".3g", unit=""):
        v = s.get(key)
        return "n/a" if v is None else (format(v, fmt) + unit)
    steps, res = s["steps"], s["segment_results"]
    offline = {"settling_status": s.get("settling_status_offline"), "tip_settling_s": s.get("tip_settling_offline_s"),
               "horizon_s": s.get("horizon_s")}
    rows = ("fallback rows, reconfiguration on" if s["reconfigure"]
            else "fallback rows, reconfiguration off" if s["fallback_rows"] else "no fallback rows")
    return (
        f"summary: N={s['n']} {settings.mode} {settings.layout}: {steps} steps ({f('sim_time_s', '.2f', ' s')} sim), "
        f"{f('steps_per_s', '.1f')} steps/s, step latency median {f('step_latency_ms_median', '.2f', ' ms')} "
        f"p99 {f('step_latency_ms_p99', '.2f', ' ms')}, first step after {f('time_to_first_step_s', '.1f', ' s')}\n"
        f"  status {s['status']}{': ' + s['reason'] if s['reason'] else ''}\n"
        + _plant_text(s)
        + f"  tip settling from the initial condition {settling_text(s) if steps else 'n/a'} (offline "
        f"{settling_text(offline) if steps else 'n/a'}), "
        f"max|u| {f('max_abs_u', '.4g', ' m/s^2')}, "
        f"deviation from offline max|dx| {f('max_abs_dev_offline', '.3g', ' m')} "
        f"= {f('rel_dev_offline', '.3g')} x max|x|\n"
        + (f"  command latency (arrival after the tick) median {f('command_latency_ms_median', '.2f', ' ms')} "
           f"p99 {f('command_latency_ms_p99', '.2f', ' ms')} (the nominal loop holds a uniform latency up to "
           f"{f('command_latency_tolerated_ms', '.2f', ' ms')}); deviation from the zero-latency loop "
           f"{f('rel_dev_ideal', '.3g')} x max|x|\n" if "rel_dev_ideal" in s else "")
        + f"  late periods {s['late_periods']} (late commands {s['late_commands']}), overruns {s['overruns']}, "
        f"late neighbour steps {s['late_neighbour_steps']}, missing commands "
        f"{s['missing_commands']}, dead {s['segments_declared_dead']}, dropped: simulator "
        f"{s['dropped_at_simulator']} segments {s['dropped_at_segments']} malformed {s['malformed_at_segments']}, "
        f"saturated steps {s['saturated_steps']}\n"
        + ("".join(f"  segment {o['segment']} lost at {o['lost_at_s']:.2f} s, "
                   + ("back at " + format(o["back_at_s"], ".2f") + " s" if o["back_at_s"] is not None else "not back")
                   + "\n"
                   for o in s["segment_outages"]))
        + "".join(f"  event: {event_text(e)}\n" for e in s["events"])
        + "".join(f"  rogue publisher on {r['topic']}: gid {r['gid']}, node {r['node']}, first seen at "
                  + ("?" if r["first_seen_s"] is None else format(r["first_seen_s"], ".2f"))
                  + f" s, action {r['action']}\n" for r in s["rogue_publishers"])
        + f"  rows: {rows}; "
        f"mode switches {s['mode_switches']}; segment results: "
        + ", ".join(f"{sum(r['source'] == src for r in res.values())} {src}"
                    for src in ("stats", "diagnostics", "none"))
        + "\n"
        f"  bag {s['bag']} ({s['bag_messages']} messages, {s.get('recorder_gaps', 'n/a')} gaps), "
        f"png {s.get('png')}, out {out}")


def summarise(out, spec, gains, settings, *, t_spawn, hung=(), shm_removed=(), failed=(), plot=True,
              injected=(), respawned=(), deaths=()) -> dict:
    """Read run.npz and the counters, compare with the offline loop, write summary.json and response.png.

    ``settings``: the run's :class:`spawner.settings.Settings` (mode, layout, reconfiguration, plan, bag).
    Returns the summary with its printed lines under ``text`` (not written to summary.json).
    """
    out = Path(out)
    run = _read_run(out)
    n, steps = spec.n, run.steps
    s = _header(run, spec, gains, settings, failed)
    if steps:
        X_off, X_ideal = _replays(run, spec, gains, settings.reconfigure)
        if "switch" in run.z.files:
            s.update(_command_latency(run, spec, gains, X_ideal))
        s.update(_deviation_offline(run, X_off))
        s.update(_settling(run, X_ideal, n))
        s.update(_step_rates(run))
    s.update(_counters(run, t_spawn))
    s.update(_segments(run, n, gains, settings, injected))
    s["events"] = _events(run, n, injected, respawned, s["segment_outages"], deaths)
    s.update(_bag_and_hosts(out, settings))
    s["hung_at_stop"] = list(hung)
    s["shm_files_removed"] = len(shm_removed)
    s["failed"] = list(failed)
    if settings.mode == "realtime":
        s["realtime_warning"] = realtime_warning(n=n, layout=settings.layout, rate_hz=gains.rate_hz, steps=steps,
                                                 steps_per_s=s.get("steps_per_s"), late_periods=s["late_periods"])
        s["latency_warning"] = latency_warning(median_ms=s.get("command_latency_ms_median"),
                                               p99_ms=s.get("command_latency_ms_p99"),
                                               tolerated_ms=s.get("command_latency_tolerated_ms"),
                                               rate_hz=gains.rate_hz)
    if plot and steps:
        s["png"] = str(plot_response(out / "response.png", run.t[: steps + 1], run.x[: steps + 1], run.u, X_ideal,
                                     spec, s))
    s["text"] = _text(s, settings, out)
    write_json_atomic(out / "summary.json", {k: v for k, v in s.items() if k != "text"})
    return s
