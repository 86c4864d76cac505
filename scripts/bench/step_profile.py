#!/usr/bin/env python3
"""Where a node's main thread spends a step: thread CPU time per piece, in a running graph.

    flock /tmp/softarm-ros.lock .venv/bin/python scripts/bench/step_profile.py --n 10 --duration 20 \\
        --gains <gain dir> --json scripts/bench/results/step_profile.jsonl

Runs ``scripts/spawn.py`` (this tree, or ``--tree``) with a ``sitecustomize`` on the nodes'
``PYTHONPATH`` that wraps the pieces of the per-step path of one segment (``--segment``) and of
the simulator with ``time.thread_time`` (the main thread's own CPU clock): the executor's
``spin_once`` (its wake-up and take, the C->Python conversion of the sample, and the callbacks run
inside it), the callbacks, the decoding of the CDR bytes, the segment protocol (``arm.segment``:
validation, bookkeeping, the law), the encoding, ``Publisher.publish``, the poll of the spin loop,
and whatever the loop does around them. Each node writes its accumulators every 500 steps; the
last window (from step 500 on, steady state) is reported per step. The wrappers cost two clock
reads each (about 0.5 us per read here): the sum is a little above the unwrapped node's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[2]

SITE = textwrap.dedent('''
    import os, sys, time, json
    _OUT = os.environ.get("STEP_PROFILE_OUT")
    _SEG = os.environ.get("STEP_PROFILE_SEGMENT", "segment_05")
    argv = " ".join(sys.argv + list(getattr(sys, "orig_argv", [])))
    _ROLE = None
    if _OUT and "soft_arm.segment_node" in argv and ("__node:=" + _SEG) in argv:
        _ROLE = _SEG
    elif _OUT and "soft_arm.beam_simulator" in argv:
        _ROLE = "beam_simulator"
    if _ROLE:
        tt = time.thread_time_ns
        ACC = {}
        STACK = []
        T0 = [None, 0]

        def wrap(name, fn):
            def w(*a, **k):
                t = tt()
                try:
                    return fn(*a, **k)
                finally:
                    d = tt() - t
                    e = ACC.get(name)
                    if e is None:
                        ACC[name] = [d, 1]
                    else:
                        e[0] += d
                        e[1] += 1
            w.__wrapped__ = fn
            return w

        def patch(obj, attr, name=None):
            setattr(obj, attr, wrap(name or attr, getattr(obj, attr)))

        STEPS = [0, None, None]      # steps, snapshot (acc copy, thread time, steps) at the window start

        def step_tick():
            STEPS[0] += 1
            s = STEPS[0]
            if s % 500 == 0:
                snap = ({k: list(v) for k, v in ACC.items()}, tt(), s)
                if STEPS[1] is not None:
                    a0, t0, s0 = STEPS[1]
                    res = {"role": _ROLE, "steps": s - s0, "main_thread_ns": snap[1] - t0,
                           "pieces": {k: [v[0] - a0.get(k, [0, 0])[0], v[1] - a0.get(k, [0, 0])[1]]
                                      for k, v in snap[0].items()}}
                    tmp = os.path.join(_OUT, _ROLE + ".json.tmp")
                    with open(tmp, "w") as f:
                        json.dump(res, f)
                    os.replace(tmp, os.path.join(_OUT, _ROLE + ".json"))
                STEPS[1] = snap

        import rclpy.publisher
        patch(rclpy.publisher.Publisher, "publish", "publish")
        import arm.wire
        patch(arm.wire, "decode_joint_state", "decode (arm.wire)")
        patch(arm.wire, "encode_joint_state", "encode (arm.wire)")
        import soft_arm.runtime as rt
        patch(rt, "spin_once", "spin_once (executor: wait, take, callbacks)")
        patch(rt, "drain", "drain")
        if _ROLE.startswith("segment"):
            import arm.segment as seg
            for m in ("on_sensor", "on_neighbour", "try_command", "at_deadline", "check_silence", "expire"):
                patch(seg.SegmentCore, m, "core." + m)
            _run_node = rt.run_node

            def run_node(*a, **k):
                cls = sys.modules["__main__"].SegmentNode
                on_sensor = cls._on_sensor

                def _on_sensor(self, data):
                    step_tick()
                    return on_sensor(self, data)
                cls._on_sensor = _on_sensor
                for m in ("_on_sensor", "_on_neighbour", "poll", "_fields", "_report", "timeout_due", "deadline",
                          "publish_diagnostic", "check_host", "on_deadline"):
                    patch(cls, m, "node." + m)
                return _run_node(*a, **k)
            rt.run_node = run_node
        else:
            import arm.simulator_core as sc
            for m in ("on_command", "advance", "begin"):
                patch(sc.SimulatorCore, m, "core." + m)
            _run_node = rt.run_node

            def run_node(*a, **k):
                cls = sys.modules["__main__"].BeamSimulator
                ps = cls.publish_step

                def publish_step(self):
                    step_tick()
                    return ps(self)
                cls.publish_step = publish_step
                for m in ("publish_step", "publish_joint_states", "_on_command", "watch_graph", "progress",
                          "publish_run_state", "advance", "gone", "_marker", "_applied", "_report"):
                    patch(cls, m, "node." + m)
                return _run_node(*a, **k)
            rt.run_node = run_node
''')


def run(tree: Path, n: int, duration: float, gains: Path, mode: str, segment: str, domain: int, bag: bool,
        extra=()) -> dict:
    work = Path(tempfile.mkdtemp(prefix="step-profile-"))
    site = work / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SITE)
    prof = work / "prof"
    prof.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = child_pythonpath(str(site), root=tree)
    env["STEP_PROFILE_OUT"] = str(prof)
    env["STEP_PROFILE_SEGMENT"] = segment
    out = work / "run"
    argv = [sys.executable, str(tree / "scripts/spawn.py"), "--n", str(n), "--gains", str(gains), "--mode", mode,
            "--duration", str(duration), "--domain-id", str(domain), "--out", str(out), "--no-plot", "--quiet",
            *([] if bag else ["--no-bag"]), *extra]
    load = os.getloadavg()
    p = subprocess.run(argv, cwd=tree, env=env, capture_output=True, text=True)
    res = {"tree": str(tree), "n": n, "mode": mode, "duration": duration, "bag": bag, "rc": p.returncode,
           "loadavg_before": load, "loadavg_after": os.getloadavg(), "time": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                                            time.gmtime())}
    if p.returncode:
        res["stderr"] = p.stderr[-800:]
    for f in sorted(prof.glob("*.json")):
        res[f.stem] = json.loads(f.read_text())
    try:
        res["cpu_ms_per_step"] = json.loads((out / "summary.json").read_text()).get("cpu_ms_per_step")
    except (OSError, ValueError):
        pass
    return res


def table(prof: dict) -> str:
    steps = prof["steps"]
    lines = [f"{prof['role']}: {steps} steps, main thread {prof['main_thread_ns'] / steps / 1e3:.1f} us per step",
             "| piece | us per step | calls per step | us per call |", "|---|---|---|---|"]
    for k, (ns, calls) in sorted(prof["pieces"].items(), key=lambda kv: -kv[1][0]):
        if calls:
            lines.append(f"| {k} | {ns / steps / 1e3:.1f} | {calls / steps:.2f} | {ns / calls / 1e3:.1f} |")
    return "\n".join(lines)


def side_by_side(rows: list, labels: dict) -> str:
    """Per (N, mode, role): the median over runs of each piece, us per step, tree by tree."""
    import statistics
    groups = {}
    for r in rows:
        for role, prof in r.items():
            if isinstance(prof, dict) and "pieces" in prof:
                key = (r["n"], r["mode"], "segment" if role.startswith("segment") else role)
                groups.setdefault(key, {}).setdefault(r["tree"], []).append((prof, r))
    out = []
    for (n, mode, role), trees in groups.items():
        names = list(trees)
        head = [labels.get(t, Path(t).name) for t in names]
        out.append(f"\n{role}, N = {n}, {mode} (median of {', '.join(str(len(trees[t])) for t in names)} runs; "
                   f"us per step of the main thread's CPU)\n")
        out.append("| piece | " + " | ".join(head) + (" | ratio |" if len(names) == 2 else " |"))
        out.append("|---|" + "---|" * (len(names) + (1 if len(names) == 2 else 0)))

        def med(t, piece):
            vals = []
            for prof, _ in trees[t]:
                st = prof["steps"]
                vals.append(prof["main_thread_ns"] / st / 1e3 if piece is None
                            else prof["pieces"].get(piece, [0, 0])[0] / st / 1e3)
            return statistics.median(vals)
        pieces = sorted({k for t in names for prof, _ in trees[t] for k in prof["pieces"]},
                        key=lambda k: -med(names[-1], k))
        for piece in [None] + pieces:
            vals = [med(t, piece) for t in names]
            if max(vals) < 1.0:
                continue
            ratio = f" {vals[0] / vals[1]:.2f} |" if len(names) == 2 and vals[1] > 0 else ""
            out.append(f"| {piece or '**main thread, total**'} | " + " | ".join(f"{v:.0f}" for v in vals) + " |"
                       + ratio)
        loads = [f"{r['loadavg_before'][0]:.1f}" for t in names for _, r in trees[t]]
        out.append(f"\n1-minute load before each run: {', '.join(loads)}")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", type=Path, default=ROOT)
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--gains", type=Path, default=None, help="gain directory (required for a run)")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    ap.add_argument("--segment", default="segment_05")
    ap.add_argument("--domain-id", type=int, default=31)
    ap.add_argument("--no-bag", action="store_true")
    ap.add_argument("--spawn-args", default="")
    ap.add_argument("--json", type=Path, default=None, help="append the result as one JSON line")
    ap.add_argument("--report", type=Path, default=None, help="print the tables of a results file")
    ap.add_argument("--compare", type=Path, default=None, help="print the medians of a results file side by side")
    ap.add_argument("--label", action="append", default=[], metavar="PATH=NAME", help="--compare: tree PATH as NAME")
    a = ap.parse_args()
    if a.compare:
        rows = [json.loads(line) for line in a.compare.read_text().splitlines() if line.strip()]
        print(side_by_side(rows, dict(x.split("=", 1) for x in a.label)))
        return 0
    if a.report:
        for line in a.report.read_text().splitlines():
            r = json.loads(line)
            print(f"\n{r['tree']} N = {r['n']} {r['mode']} bag {'on' if r['bag'] else 'off'}, load "
                  f"{r['loadavg_before'][0]:.1f} / {r['loadavg_after'][0]:.1f}, {r['time']}")
            for k in sorted(r):
                if isinstance(r[k], dict) and "pieces" in r[k]:
                    print(table(r[k]))
        return 0
    if a.gains is None:
        ap.error("--gains is required for a run")
    r = run(a.tree.resolve(), a.n, a.duration, a.gains.resolve(), a.mode, a.segment, a.domain_id, not a.no_bag,
            a.spawn_args.split())
    for k in sorted(r):
        if isinstance(r[k], dict) and "pieces" in r[k]:
            print(table(r[k]))
    print("rc", r["rc"], "load", r["loadavg_before"], r["loadavg_after"], r.get("stderr", ""))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        with open(a.json, "a") as f:
            f.write(json.dumps(r) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
