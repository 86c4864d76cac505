"""Interrupt full graph runs at random moments and check the bag each one leaves.

Each run is ``scripts/spawn.py --n N --mode lockstep --duration D`` (one process per segment,
bag on) interrupted at a random moment (15 % of the runs while the graph starts, the others
0 to 1.15 times the stepping time after the first step; the stepping time is the median of the
last five runs that ended by themselves, at first that of a calibration run), in one of four ways:

* ``sigint`` / ``sigterm``: the signal to the spawner (Ctrl-C, ``kill``); it stops the graph
  (SIGINT, then SIGTERM, then SIGKILL after its grace period) and writes the summary;
* ``kill_spawner``: SIGKILL to the spawner; its children get SIGTERM from PR_SET_PDEATHSIG and
  the simulator still closes the bag;
* ``kill_simulator``: SIGKILL to the simulator itself; the bag has no summary or metadata.yaml,
  and ``python -m rosio.bag reindex`` is the recovery step.

A signal that comes after the run has ended by itself finds a completed run (outcome
``completed``); one that comes before the simulator opened its bag leaves no bag, and one that
comes while its constructor runs an empty closed bag and no results.

For every bag the check is: rosbags opens it; the message count of metadata.yaml, of the MCAP
summary and of the messages read agree, per topic too; every message deserialises; the /clock
stamps are 0, dt, 2 dt, ... without a gap; every segment has one sensor message per /clock
message; for a closed bag, the recorder's own count (recorder.json and summary.json
``bag_messages``) equals the bag's and the /clock count is the number of steps in run.npz or one
more; for a reindexed bag, the segments' sensor counts are within one of the /clock count (the
chunk in progress may end within a step). No process of a run may outlive it.

Results go to ``--results`` (JSON, rewritten after every run). Usage::

    python scripts/bench/stress_bag_interrupt.py --runs 200 --out out/stress_bag --results out/stress_bag/results.json

Run it where no other graph shares the DDS domain (``--domain-id``, default 211), e.g. in a
network namespace of its own.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "soft_arm"))

from common.atomic import atomic_file  # noqa: E402
from common.procs import process_alive  # noqa: E402
from common.pythonpath import child_pythonpath  # noqa: E402

KINDS = ("sigint", "sigterm", "kill_spawner", "kill_simulator")
WEIGHTS = (0.35, 0.35, 0.15, 0.15)


def _pids(run: Path) -> dict:
    try:
        return json.loads((run / "spawn.json").read_text()).get("pids", {})
    except (OSError, ValueError):
        return {}


def check_bag(bag: Path, *, reindexed: bool, dt_ns: int, n: int, steps: int | None = None,
              sim_count: int | None = None) -> tuple:
    """Read one bag and return (facts, problems)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    problems = []
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    meta_topics = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    counts: Counter = Counter()
    clock = []
    with Reader(bag) as r:
        summary_total = r.message_count
        summary_topics = {c.topic: c.msgcount for c in r.connections}
        for conn, t, raw in r.messages():
            counts[conn.topic] += 1
            msg = store.deserialize_cdr(raw, conn.msgtype)   # raises on a damaged payload
            if conn.topic == "/clock":
                clock.append((t, msg.clock.sec * 1_000_000_000 + msg.clock.nanosec))
    total = sum(counts.values())
    if not (meta["message_count"] == summary_total == total):
        problems.append(f"counts differ: metadata {meta['message_count']}, summary {summary_total}, read {total}")
    for topic in set(meta_topics) | set(summary_topics) | set(counts):
        if not (meta_topics.get(topic, 0) == summary_topics.get(topic, 0) == counts.get(topic, 0)):
            problems.append(f"{topic}: metadata {meta_topics.get(topic, 0)}, summary "
                            f"{summary_topics.get(topic, 0)}, read {counts.get(topic, 0)}")
    want = [k * dt_ns for k in range(len(clock))]
    if [c[1] for c in clock] != want or [c[0] for c in clock] != want:
        problems.append("/clock stamps are not 0, dt, 2 dt, ... without a gap")
    nc = len(clock)
    # /arm/joint_states: one per step, the run's final state too (which has no /clock).
    nj = counts.get("/arm/joint_states", 0)
    if nj not in ((nc - 1, nc, nc + 1) if reindexed else (nc, nc + 1)):
        problems.append(f"{nj} /arm/joint_states messages for {nc} /clock messages")
    if steps is not None and nc not in (steps, steps + 1):
        problems.append(f"{nc} /clock messages for {steps} steps in run.npz")
    if sim_count is not None and sim_count != total:
        problems.append(f"the recorder counted {sim_count} bag messages, the bag holds {total}")
    return {"messages": total, "clock": nc}, problems


def one_run(i: int, args, rng: random.Random, gains: Path, t_started: float, t_stepping: float) -> dict:
    from spawner.supervise import shm_snapshot
    run = Path(args.out) / f"run_{i:04d}"
    kinds = [k for k in KINDS if k in args.kinds]
    kind = rng.choices(kinds, [w for k, w in zip(KINDS, WEIGHTS) if k in args.kinds])[0]
    # 15 % while the graph starts (before and after the simulator opens its bag), the rest
    # while it steps, stops or has ended (0 to 1.15 x the current estimate of the stepping time)
    phase = "startup" if rng.random() < 0.15 else "stepping"
    delay = rng.uniform(0.3, max(0.5, t_started)) if phase == "startup" else rng.uniform(0.0, 1.15 * t_stepping)
    rec = {"run": i, "kind": kind, "phase": phase, "delay_s": round(delay, 3), "problems": []}
    shm_before = shm_snapshot()
    log = open(Path(args.out) / f"run_{i:04d}.log", "wb")
    cmd = [PY, str(ROOT / "scripts" / "spawn.py"), "--n", str(args.n), "--gains", str(gains),
           "--duration", str(args.duration), "--mode", "lockstep", "--out", str(run),
           "--domain-id", str(args.domain_id), "--no-plot", "--quiet"]
    t0 = time.monotonic()
    sp = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    log.close()
    try:
        return _interrupt_and_check(rec, sp, run, args, phase, delay, kind, t0, shm_before)
    finally:
        if sp.poll() is None:     # this script itself was stopped: stop the graph as Ctrl-C would
            sp.send_signal(signal.SIGINT)
            sp.wait()


def _interrupt_and_check(rec, sp, run, args, phase, delay, kind, t0, shm_before) -> dict:
    from spawner.supervise import clean_shm
    if phase == "stepping":       # the delay counts from the first step
        t_lim = time.monotonic() + 180
        while not (run / "started.json").exists() and sp.poll() is None and time.monotonic() < t_lim:
            time.sleep(0.02)
        rec["started_after_s"] = round(time.monotonic() - t0, 2)
    t_first = time.monotonic()
    try:
        sp.wait(timeout=delay)
        rec["outcome"] = "completed"          # ended by itself before the signal
        if phase == "stepping":
            rec["stepping_s"] = round(time.monotonic() - t_first, 2)
    except subprocess.TimeoutExpired:
        rec["outcome"] = "interrupted"
        pids = _pids(run)
        if kind == "sigint":
            sp.send_signal(signal.SIGINT)
        elif kind == "sigterm":
            sp.send_signal(signal.SIGTERM)
        elif kind == "kill_spawner":
            sp.kill()
        else:
            sim = pids.get("beam_simulator")
            if sim and process_alive(sim):
                os.kill(sim, signal.SIGKILL)
            else:
                rec["outcome"] = "no_simulator_yet"
                sp.send_signal(signal.SIGINT)
    t_sig = time.monotonic()
    try:
        rec["spawner_status"] = sp.wait(timeout=60)
    except subprocess.TimeoutExpired:
        rec["problems"].append("spawner still running 60 s after the signal")
        sp.kill()
        rec["spawner_status"] = sp.wait()
    rec["stop_s"] = round(time.monotonic() - t_sig, 2)
    # Every child must be gone (after a spawner SIGKILL they stop on their PDEATHSIG SIGTERM).
    pids = _pids(run)
    t_wait = time.monotonic() + 20
    while any(process_alive(p) for p in pids.values()) and time.monotonic() < t_wait:
        time.sleep(0.1)
    left = [name for name, p in pids.items() if process_alive(p)]
    if left:
        rec["problems"].append(f"processes outlived the run: {left}")
        for name in left:
            try:
                os.kill(pids[name], signal.SIGKILL)
            except ProcessLookupError:
                pass
    rec["children_gone_s"] = round(time.monotonic() - t_sig, 2)
    if kind == "kill_spawner" or rec["problems"]:
        clean_shm(shm_before)   # the spawner's own cleanup did not run
    rec["wall_s"] = round(time.monotonic() - t0, 2)

    bag = run / "bag"
    if not bag.exists():
        rec["bag"] = "none"
        if rec["outcome"] == "completed":
            rec["problems"].append("a completed run left no bag")
        return _finish(rec, run, args)
    try:
        sim = json.loads((run / "simulator.json").read_text())
    except (OSError, ValueError):
        sim = None
    reindexed = not (bag / "metadata.yaml").exists()
    if reindexed and not (kind == "kill_simulator" and rec["outcome"] == "interrupted"):
        rec["problems"].append("no metadata.yaml although the simulator was not SIGKILLed")
    if reindexed:
        r = subprocess.run([PY, "-m", "rosio.bag", "reindex", str(bag)], capture_output=True, text=True,
                           cwd=ROOT, env=dict(os.environ, PYTHONPATH=child_pythonpath()))
        rec["reindex"] = r.stdout.strip() or r.stderr.strip()
        if r.returncode != 0:
            rec["problems"].append(f"reindex exited {r.returncode}: {r.stderr.strip()}")
            return _finish(rec, run, args)
    rec["bag"] = "reindexed" if reindexed else "closed"
    steps = sim_count = None
    if not reindexed:
        if sim is None:
            # A stop during the simulator's constructor: it closes the bag it had just opened
            # (no messages) and writes no results, so the spawner writes no summary either.
            rec["simulator_constructed"] = False
        else:
            try:        # the bag's writer is the recorder (its own process)
                sim_count = json.loads((run / "recorder.json").read_text()).get("bag_messages")
            except (OSError, ValueError):
                sim_count = None
            steps = int(np.load(run / "run.npz")["u"].shape[0])
            rec["steps"] = steps
        summary = run / "summary.json"
        if sim is not None and (kind in ("sigint", "sigterm") or rec["outcome"] == "completed"):
            if not summary.exists():
                rec["problems"].append("no summary.json")
            else:
                s = json.loads(summary.read_text())
                if s.get("bag_messages") != sim_count:
                    rec["problems"].append(f"summary.json bag_messages {s.get('bag_messages')} != "
                                           f"recorder.json {sim_count}")
                if s.get("hung_at_stop"):
                    rec["problems"].append(f"needed SIGKILL at stop: {s['hung_at_stop']}")
    try:
        facts, problems = check_bag(bag, reindexed=reindexed, dt_ns=10_000_000, n=args.n, steps=steps,
                                    sim_count=sim_count)
        rec.update(facts)
        rec["problems"] += problems
        if rec.get("simulator_constructed") is False and facts["messages"]:
            rec["problems"].append("messages in the bag of a simulator that never finished its constructor")
    except Exception as e:  # noqa: BLE001  (an unreadable bag is the failure this script looks for)
        rec["problems"].append(f"unreadable bag: {type(e).__name__}: {e}")
    return _finish(rec, run, args)


def _finish(rec, run, args):
    if not rec["problems"] and not args.keep:
        shutil.rmtree(run, ignore_errors=True)
        (Path(args.out) / f"{run.name}.log").unlink(missing_ok=True)
    return rec


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--n", type=int, default=4, help="segments (default 4)")
    p.add_argument("--duration", type=float, default=3.0, help="sim time of a run, s (default 3)")
    p.add_argument("--out", required=True, help="directory for the runs (failed runs are kept)")
    p.add_argument("--results", required=True, help="JSON file, rewritten after every run")
    p.add_argument("--domain-id", type=int, default=211)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--keep", action="store_true", help="keep every run directory, not only failed ones")
    p.add_argument("--kinds", default=",".join(KINDS), help=f"interruptions to draw from (default {','.join(KINDS)})")
    args = p.parse_args(argv)
    args.kinds = args.kinds.split(",")
    if not args.kinds or set(args.kinds) - set(KINDS):
        p.error(f"--kinds: choose from {','.join(KINDS)}")
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))   # so that the graph of the run is stopped
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    gains = out / f"gains_n{args.n}"
    if not gains.exists():
        subprocess.run([PY, "-m", "synthesis", "--n", str(args.n), "--out", str(gains), "--no-figures", "--quiet"],
                       check=True, cwd=ROOT)
    # One uninterrupted run sets the range of the interrupt times: its start-up time and its
    # stepping time (first step to exit).
    t0 = time.monotonic()
    cal = out / "calibration"
    shutil.rmtree(cal, ignore_errors=True)
    sp = subprocess.Popen([PY, str(ROOT / "scripts" / "spawn.py"), "--n", str(args.n), "--gains", str(gains),
                           "--duration", str(args.duration), "--out", str(cal), "--domain-id", str(args.domain_id),
                           "--no-plot", "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not (cal / "started.json").exists() and sp.poll() is None:
        time.sleep(0.02)
    t_started = time.monotonic() - t0
    if sp.wait() != 0:
        raise SystemExit("the calibration run failed (see its logs)")
    t_stepping = time.monotonic() - t0 - t_started
    results = {"command": " ".join([Path(PY).name, *sys.argv]), "n": args.n, "kinds": args.kinds,
               "duration": args.duration,
               "seed": args.seed, "calibration_started_s": round(t_started, 2),
               "calibration_stepping_s": round(t_stepping, 2), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
               "runs": []}
    seen = []    # stepping times of runs that ended by themselves: the load on the machine varies
    for i in range(args.runs):
        estimate = statistics.median(seen[-5:]) if seen else t_stepping
        rec = one_run(i, args, rng, gains, t_started, estimate)
        if "stepping_s" in rec:
            seen.append(rec["stepping_s"])
        results["runs"].append(rec)
        runs = results["runs"]
        results["done"] = len(runs)
        results["failed"] = sum(1 for r in runs if r["problems"])
        results["by_kind"] = {k: dict(Counter(f"{r['phase']}/{r['outcome']}/{r['bag']}" for r in runs
                                              if r["kind"] == k)) for k in KINDS}
        results["bags_checked"] = sum(1 for r in runs if r["bag"] in ("closed", "reindexed"))
        results["max_stop_s"] = {k: max([r["stop_s"] for r in runs if r["kind"] == k], default=None) for k in KINDS}
        results["updated"] = time.strftime("%Y-%m-%d %H:%M:%S")
        text = json.dumps(results, indent=1).encode()
        atomic_file(Path(args.results), lambda f: f.write(text))
        print(f"run {i}: {rec['kind']} ({rec['phase']}) after {rec['delay_s']} s: {rec['outcome']}, bag {rec['bag']}, "
              f"{rec.get('messages', '-')} messages, stop {rec['stop_s']} s"
              + (f"  PROBLEMS {rec['problems']}" if rec["problems"] else ""), flush=True)
    print(f"{results['done']} runs, {results['failed']} with problems")
    return 1 if results["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
