#!/usr/bin/env python3
"""``make docs``: regenerate what the README and the docs quote from a design or a run.

    python scripts/make_docs.py            # the figures quoted from designs' data (quick)
    python scripts/make_docs.py --demo     # also the `make demo` console block (runs the demo, ~1 min)
    python scripts/make_docs.py --listings # also the README's `ros2` blocks against a running N = 40 arm
                                           # (node / topic list, echo, hz, param, the kick) and its rate

Each quoted figure (:data:`QUOTES`) is read from its source file and written into the document
where its pattern matches; each table (:data:`TABLES`: the fault-tolerance and reproduction tables)
is built from committed data (``docs/data/``, ``scripts/bench/results/fault_tolerant_limits.jsonl``) and written
between its ``<!-- TAG:start -->`` / ``<!-- TAG:end -->`` markers, its first line naming the data,
the command that made it and the scenario set; ``docs/foxglove_layout.json`` is written by
``scripts/foxglove_layout.py``; ``tests/test_docs.py`` fails when a document and its source disagree.
With ``--demo`` the console block after "Output of `make demo`" is replaced by the output of a
fresh run, with the date and the machine it ran on, and ``docs/figures/demo_response.png`` by that
run's ``response.png``.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (document, label, source JSON, key path, format (a format spec, or a function of the value), regex
#: whose group 1 is the quoted figure).
QUOTES = [
    ("README.md", "segment 9 dead, fallback rows: spectral radius", "docs/data/fault_demo.json", ("rho_one_dead",),
     ".4f", r"has spectral radius ([0-9.]+) at 100 Hz with its\s+neighbours on their fallback rows"),
    ("README.md", "segment 9 dead, no fallback rows: spectral radius", "docs/data/fault_demo.json",
     ("rho_one_dead_no_reconfig",), ".4f", r"neighbours on their fallback rows and ([0-9.]+) without"),
    ("docs/FAULT_TOLERANCE.md", "segment 9 dead, fallback rows: spectral radius", "docs/data/fault_demo.json",
     ("rho_one_dead",), ".4f", r"one-dead spectral radius ([0-9.]+) with the fallback\s+rows"),
    ("docs/FAULT_TOLERANCE.md", "segment 9 dead, no fallback rows: spectral radius", "docs/data/fault_demo.json",
     ("rho_one_dead_no_reconfig",), ".4f", r"with the fallback\s+rows, ([0-9.]+) without"),
    ("README.md", "default design N=40: tip settling", "ros2_ws/src/soft_arm/config/gains_n40/report.json",
     ("tip_settling_s",), ".2f", r"the default \| \*\*([0-9.]+) s\*\*"),
    ("README.md", "default design N=40: max |u|", "ros2_ws/src/soft_arm/config/gains_n40/report.json",
     ("max_abs_u",), ".1f", r"the default \| \*\*[0-9.]+ s\*\* \| ([0-9.]+) m/s\^2"),
    ("README.md", "default design N=40: nominal spectral radius", "ros2_ws/src/soft_arm/config/gains_n40/report.json",
     ("radii", "nominal", "rho"), ".4f", r"the default \| \*\*[0-9.]+ s\*\* \| [0-9.]+ m/s\^2 \| ([0-9.]+) \|"),
    ("docs/FAULT_TOLERANCE.md", "shipped gains_n40: worst required spectral radius",
     "ros2_ws/src/soft_arm/config/gains_n40/report.json", ("fault_tolerance", "worst_required", "rho"), ".5f",
     r"its worst required scenario is ([0-9.]+) against"),
    ("docs/FAULT_TOLERANCE.md", "design N=40 of the table: worst required spectral radius",
     "docs/data/fault_tolerance/n40.json", ("fault_tolerance", "worst_required", "rho"), ".5f",
     r"against this row's ([0-9.]+);"),
    ("README.md", "fault demo, --no-reconfigure: the step the simulator stopped at", "docs/data/fault_demo.json",
     ("runs", "no_reconfigure", "status"), lambda status: status.removeprefix("diverged at step "),
     r"the simulator stops it\s+at step ([0-9]+) \(\|w\| > 10 m\)"),
    ("README.md", "fault demo: deviation from the offline switched loop", "docs/data/fault_demo.json",
     ("runs", "reconfigure", "rel_dev_offline"), ".0e",
     r"the run equals the offline\s+switched loop to ([0-9.e+-]+) x"),
    ("README.md", "fault demo: recovery after the kick", "docs/data/fault_demo.json",
     ("runs", "reconfigure", "recovered_after_s"), ".2f",
     r"the\s+tip is back within 5 % of the kick's peak ([0-9.]+) s after the kick"),
]


def _script(name: str):
    """A module of ``scripts/`` (the table builders live beside the commands that make their data)."""
    import importlib.util
    here = Path(__file__).resolve().parent
    spec = importlib.util.spec_from_file_location(name, here / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    if str(here.parent) not in sys.path:
        sys.path.insert(0, str(here.parent))
    spec.loader.exec_module(mod)
    return mod


FT_DATA = "docs/data/fault_tolerance"
FT_NS = (4, 6, 10, 20, 40)


def _ft_sources() -> list:
    return [ROOT / FT_DATA / f"n{n}.json" for n in FT_NS]


def _ft_caption(srcs) -> str:
    """Which designs and which scenario set the fault-tolerance figures come from."""
    reps = [json.loads(p.read_text()) for p in srcs]
    dates = sorted({r.get("saved", "?") for r in reps})
    cmd = reps[0].get("command", "?").replace(f"--n {reps[0]['n']}", "--n N").replace(f"n{reps[0]['n']}", "nN")
    r0 = reps[0]
    lo, hi = r0.get("e_range", (0.5, 2.0))
    return (f"Source: `{FT_DATA}/n{{{','.join(str(r['n']) for r in reps)}}}.json`, the report.json of `{cmd}` "
            f"(the default method; saved {', '.join(dates)} by `scripts/fault_tolerance_table.py --save`); "
            f"scenario set: the required loops above (nominal, E x{lo:g} and x{hi:g}, delay, every `dead j` at "
            f"the three E factors) at {r0['rate_hz']:g} Hz, and the pairs `pair j+k` (E x1, reported only).")


def table_ft_designs() -> str:
    srcs = _ft_sources()
    return _ft_caption(srcs) + "\n\n" + _script("fault_tolerance_table").design_table(srcs)


def table_ft_sweep() -> str:
    src = f"{FT_DATA}/sweep.jsonl"
    return (f"Source: `{src}`, the output of `OPENBLAS_NUM_THREADS=1 .venv/bin/python "
            f"scripts/bench/fault_tolerance_study.py sweep 5,7,8,12,16,25,35 > {src}` (the default method at "
            "100 Hz, E range 0.5-2; the required scenario set above).\n\n"
            + _script("fault_tolerance_table").sweep_table(ROOT / src))


def table_ft_compare() -> str:
    src = f"{FT_DATA}/compare.jsonl"
    return (f"Source: `{src}`, the output of `OPENBLAS_NUM_THREADS=1 .venv/bin/python "
            f"scripts/bench/fault_tolerance_study.py compare 4,6,10,20,40 > {src}` (one robust K, the required "
            f"scenario set above at 100 Hz, rows without reconfiguration), beside the designs of the first table "
            f"(`{FT_DATA}/nN.json`, rows in force).\n\n"
            + _script("fault_tolerance_table").compare_table(ROOT / src, _ft_sources()))


def table_ft_limits() -> str:
    src = "scripts/bench/results/fault_tolerant_limits.jsonl"
    lines = [json.loads(x) for x in (ROOT / src).read_text().splitlines() if x.strip()]
    dated = sorted({x["date"] for x in lines if "date" in x})
    undated = sorted({x["n"] for x in lines if "date" not in x})
    when = (f"N = {', '.join(str(n) for n in sorted({x['n'] for x in lines if 'date' in x}))} designed on "
            f"{', '.join(dated)}" if dated else "")
    if undated:
        when += ("; " if when else "") + (f"N = {', '.join(map(str, undated))} from an earlier run of the grid "
                                          "(no date recorded; the code of that time)")
    return (f"Source: `{src}` (`scripts/bench/fault_tolerant_limits.py`, one line per design: {when}); "
            "scenario set: the required loops above at each rate and damping.\n\n"
            + _script("fault_tolerant_limits_table").table(ROOT / src))


def table_fault_demo() -> str:
    src = "docs/data/fault_demo.json"
    d = json.loads((ROOT / src).read_text())
    out = [f"Source: `{src}` (`{d['command']}`): N = {d['n']}, its own gains (`{d['gains']}`), segment "
           f"{d['segment']} killed at {d['kill_at_s']:g} s of sim time, the tip kicked at {d['kick_at_s']:g} s"
           + (f" (applied at the step of {d['runs']['reconfigure']['kick_applied_s']:g} s; the recovery is counted "
              "from there, as the run's summary prints it)" if "kick_applied_s" in d["runs"]["reconfigure"] else "")
           + "; lockstep.", "",
           "| run | end | tip back within 5 % of the kick's peak | deviation from the offline switched loop |",
           "|---|---|---|---|"]
    for key, label in (("reconfigure", "reconfiguration (default)"), ("no_reconfigure", "`--no-reconfigure`")):
        r = d["runs"][key]
        t_end = r.get("kick_applied_s", d["kick_at_s"]) + r["horizon_s"]
        end = (f"completed, {t_end:.2f} s" if r["status"] == "completed"
               else r["status"].replace("diverged at step", "diverged, stopped at step"))
        back = "never" if r["recovered_after_s"] is None else f"{r['recovered_after_s']:.2f} s after the kick"
        out.append(f"| {label} | {end} | {back} | {r['rel_dev_offline']:.1e} x max abs x |")
    return "\n".join(out)


#: (document, tag, what the table shows, builder): each table is written between
#: ``<!-- TAG:start -->`` and ``<!-- TAG:end -->`` of its document from committed data.
TABLES = [
    ("docs/FAULT_TOLERANCE.md", "ft-designs", "fault-tolerant designs N = 4..40, before / after", table_ft_designs),
    ("docs/FAULT_TOLERANCE.md", "ft-sweep", "fault-tolerant designs at more N", table_ft_sweep),
    ("docs/FAULT_TOLERANCE.md", "ft-compare", "one robust K against the fallback rows", table_ft_compare),
    ("docs/FAULT_TOLERANCE.md", "ft-limits", "where a design exists: rates and damping", table_ft_limits),
    ("docs/FAULT_TOLERANCE.md", "ft-demo", "the fault demo over the node graph", table_fault_demo),
    ("docs/REPRODUCTION.md", "table", "Algorithms 1-3 and the other methods at N = 40",
     lambda: _script("reproduce_paper").table(ROOT / "docs/data/reproduction", 40,
                                              ["alg1", "alg2", "alg3", "nonsmooth", "sampled", "default"])),
    ("docs/REPRODUCTION.md", "table-lowrank", "Algorithms 1-3 at N = 40, lowrank K-step",
     lambda: _script("reproduce_paper").table(ROOT / "docs/data/reproduction_lowrank", 40, ["alg1", "alg2", "alg3"])),
    ("docs/REPRODUCTION.md", "table-n10", "Algorithms 1-3 at N = 10",
     lambda: _script("reproduce_paper").table(ROOT / "docs/data/reproduction_n10", 10, ["alg1", "alg2", "alg3"])),
]


def _block(text: str, tag: str):
    """(start, end) of the text between a document's markers of ``tag``, or None."""
    a, b = f"<!-- {tag}:start -->\n", f"\n<!-- {tag}:end -->"
    i = text.find(a)
    j = text.find(b, i + len(a)) if i >= 0 else -1
    return None if i < 0 or j < 0 else (i + len(a), j)


def table_mismatches() -> list:
    """(document, tag, what) of every generated table whose document differs from its data (or has no
    markers for it)."""
    out = []
    for doc, tag, what, build in TABLES:
        text = (ROOT / doc).read_text()
        span = _block(text, tag)
        if span is None or text[span[0]:span[1]] != build():
            out.append((doc, tag, what if span is not None else what + ": no markers"))
    return out


def write_tables() -> list:
    """Rewrite every generated table from its data; returns the (document, tag) that changed."""
    changed = []
    for doc, tag, what, build in TABLES:
        p = ROOT / doc
        text = p.read_text()
        span = _block(text, tag)
        if span is None:
            raise SystemExit(f"error: {doc}: no <!-- {tag}:start --> / <!-- {tag}:end --> markers for the table "
                             f"'{what}'")
        new = build()
        if text[span[0]:span[1]] != new:
            changed.append((doc, tag))
            p.write_text(text[:span[0]] + new + text[span[1]:])
    return changed


def _get(data, path):
    for k in path:
        data = data[k]
    return data


def _format(value, fmt) -> str:
    return fmt(value) if callable(fmt) else format(value, fmt)


def quoted_values() -> dict:
    """document -> [(label, the figure as it must appear)]."""
    out = {}
    for doc, label, src, path, fmt, _ in QUOTES:
        value = _get(json.loads((ROOT / src).read_text()), path)
        out.setdefault(doc, []).append((label, _format(value, fmt)))
    return out


def mismatches() -> list:
    """(document, label, quoted, source value) of every quote whose document disagrees with its source
    (quoted None: the pattern is not found)."""
    out = []
    for doc, label, src, path, fmt, pattern in QUOTES:
        want = _format(_get(json.loads((ROOT / src).read_text()), path), fmt)
        m = re.search(pattern, (ROOT / doc).read_text())
        if m is None or m.group(1) != want:
            out.append((doc, label, None if m is None else m.group(1), want))
    return out


def write_quotes() -> list:
    """Rewrite every quoted figure; returns the (document, label, old, new) that changed."""
    changed = []
    for doc, label, src, path, fmt, pattern in QUOTES:
        p = ROOT / doc
        text = p.read_text()
        new = _format(_get(json.loads((ROOT / src).read_text()), path), fmt)
        m = re.search(pattern, text)
        if m is None:
            raise SystemExit(f"error: {doc}: the quote '{label}' is not where its pattern expects it: {pattern}")
        if m.group(1) != new:
            changed.append((doc, label, m.group(1), new))
            text = text[:m.start(1)] + new + text[m.end(1):]
            p.write_text(text)
    return changed


def machine() -> str:
    cpus = subprocess.run(["nproc"], capture_output=True, text=True).stdout.strip() or "?"
    return f"{platform.node() or 'this machine'}, {cpus} cores, {platform.system()} {platform.release()}"


def write_demo() -> None:
    """Run the demo and put its console output into the README's block, with date and machine."""
    cmd = ["make", "-s", "demo"]
    t0 = time.time()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.time() - t0
    png = ROOT / "out" / "demo" / "response.png"
    if r.returncode == 0 and png.exists():     # the README's figure is that run's response.png
        (ROOT / "docs" / "figures" / "demo_response.png").write_bytes(png.read_bytes())
    out = r.stdout.replace(str(ROOT), "/path/to/checkout").strip()
    readme = ROOT / "README.md"
    text = readme.read_text()
    head = re.search(r"Output of `make demo`[^\n]*\n(?:[^\n]*\n)*?\n```console\n\$ make demo\n", text)
    if head is None:
        raise SystemExit("error: README.md: the demo's console block is not where make_docs expects it")
    end = text.index("```", head.end())
    stamp = (f"Output of `make demo` (after the first-time install; regenerated by `make docs` on "
             f"{time.strftime('%Y-%m-%d', time.gmtime())}, {machine()}, {wall:.0f} s wall, exit status "
             f"{r.returncode}):\n\n```console\n$ make demo\n")
    text = text[:head.start()] + stamp + out + "\n" + text[end:]
    up = re.search(r"graph complete after ([0-9.]+) s", out)
    timing = re.compile(r"`make demo` takes about [^\n]*\n[^\n]*?(?:lockstep steps|measured it)\)\.")
    if up and timing.search(text):
        text = timing.sub(f"`make demo` takes about {wall / 60:.0f} min on this machine ({float(up.group(1)):.0f} s "
                          "until all\n41 processes are up and matched, then 2000 lockstep steps; `make docs DEMO=1` "
                          "measured it).", text, count=1)
    readme.write_text(text)


def _elide(lines, keep_first: int = 2) -> list:
    """A listing as the README shows it: everything but the segments, of which the first ones, an
    ellipsis and the last."""
    seg = [i for i, line in enumerate(lines) if re.search(r"/segment_\d+", line)]
    if len(seg) <= keep_first + 2:
        return list(lines)
    first_seg = re.search(r"/segment_\d+", lines[seg[0]]).group(0)
    head = [i for i in seg if first_seg in lines[i]]
    shown = set(seg[:keep_first]) if len(head) < keep_first else set(head)
    out, gap = [], False
    for i, line in enumerate(lines):
        if i in seg and i not in shown and i != seg[-1]:
            if not gap:
                out.append("...")
                gap = True
            continue
        out.append(line)
    return out


#: The README's console block of the arm that the listings look at (its command as a user types it).
SPAWN_BLOCK = ("```console\n$ .venv/bin/python scripts/spawn.py --n 40 --duration 0 --domain-id 101 "
               "--out runs/inspect40\n")
#: The stamp line before that block: date, machine and the first call's time of the run that made
#: the block and the listings below it.
LISTINGS_STAMP = re.compile(r"Output of that command and of the `ros2` listings below \(regenerated by "
                            r"`make docs DEMO=1` on [0-9]{4}-[0-9]{2}-[0-9]{2}, [^\n]*\):\n")
#: The README sentence quoting the first listing's time.
FIRST_CALL = re.compile(r"so the first listing answers at once \(([0-9.]+) s for the first `ros2 node list` of "
                        r"the listings above, `make docs DEMO=1` on ([0-9-]+)\)")


def listings_stamp(date: str, first_s: float) -> str:
    return (f"Output of that command and of the `ros2` listings below (regenerated by `make docs DEMO=1` on "
            f"{date}, {machine()}; the first `ros2 node list` took {first_s:.1f} s):\n")


def readme_listing_stamps(text: str) -> list:
    """What is missing of the stamps of the README's listings (empty when the spawn block and the
    listings carry the date and machine of their run and the sentence quotes its first call)."""
    missing = []
    m = LISTINGS_STAMP.search(text)
    if m is None or not text[m.end():].lstrip("\n").startswith(SPAWN_BLOCK):
        missing.append("the stamp line before the spawn block")
    f = FIRST_CALL.search(text)
    if f is None:
        missing.append("the first call's time in the daemon sentence")
    elif m is not None:
        stamped = re.search(r"took ([0-9.]+) s\)", m.group(0))
        if stamped is None or stamped.group(1) != f.group(1) or f.group(2) not in m.group(0):
            missing.append("the daemon sentence and the stamp line disagree")
    return missing


#: The README's other commands against the running arm, after the listings, in its order: the
#: command as the README shows it and how many lines of its output it shows (None: all).
ARM_COMMANDS = [
    ("topic echo /arm/segment_07/state --once", None),
    ("param get /arm/segment_07 k_w", None),
    ("param get /arm/segment_07 k_v", None),
    ("param dump /arm/segment_07", 4),
    ("service call /arm/beam_simulator/kick std_srvs/srv/Trigger", None),
    ("topic echo /arm/segment_40/state --field velocity --once", None),
]
#: The README sentence quoting the achieved rate (``ros2 topic hz``) and the run's own summary.
RATE_SENTENCE = re.compile(r"about [0-9.]+ steps/s in the output above\n\(the spawner's summary of that run: "
                           r"[0-9.]+ steps/s on average, deviation from the offline simulation\n[0-9.e+-]+ m:")
HZ_S = 8.0      # how long `ros2 topic hz` runs before its Ctrl-C


def replace_output(text: str, cmd: str, out: list) -> str:
    """``text`` with the output lines after the README's ``$ ros2 CMD`` line (up to the next ``$ ``
    line or the end of its block) replaced by ``out``."""
    m = re.search(rf"^\$ ros2 {re.escape(cmd)}(?:  +#[^\n]*)?\n", text, re.M)
    if m is None:
        raise SystemExit(f"error: README.md: no block for `ros2 {cmd}`")
    end = re.compile(r"^(\$ |```)", re.M).search(text, m.end()).start()
    return text[:m.end()] + "".join(line + "\n" for line in out) + text[end:]


def hz_shown(lines: list) -> list:
    """`ros2 topic hz` as the README shows it: its first report, an ellipsis, its last, the Ctrl-C."""
    starts = [i for i, line in enumerate(lines) if line.startswith("average rate:")]
    if len(starts) < 2:
        raise SystemExit(f"error: ros2 topic hz reported {len(starts)} times in {HZ_S:g} s")
    first = lines[starts[0]:starts[1]]
    last = [line for line in lines[starts[-1]:] if line.strip()]
    return first + ["..."] + last + ["^C"]


def _arm_commands(ros2: str, env: dict) -> tuple:
    """Run the README's commands against the arm: ({cmd: shown lines}, the hz block)."""
    import signal
    shown = {}
    hz = subprocess.Popen([ros2, "topic", "hz", "/arm/segment_07/state"], env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
    time.sleep(HZ_S)
    hz.send_signal(signal.SIGINT)
    hz_lines = hz.communicate(timeout=60)[0].splitlines()
    for cmd, keep in ARM_COMMANDS:
        r = subprocess.run([ros2, *cmd.split()], env=env, capture_output=True, text=True, timeout=120)
        if r.returncode != 0:
            raise SystemExit(f"error: ros2 {cmd}: exit status {r.returncode}: {r.stderr.strip()[-300:]}")
        out = r.stdout.splitlines()
        shown[cmd] = out if keep is None else out[:keep] + ["    ..."]
    return shown, hz_shown(hz_lines)


def rate_sentence(hz_block: list, summary: str) -> str:
    """The README's sentence on the achieved rate, from the hz block and the run's summary lines."""
    rate = float([line for line in hz_block if line.startswith("average rate:")][-1].split(":")[1])
    steps = re.search(r"([0-9.]+) steps/s", summary)
    dev = re.search(r"max\|dx\| ([0-9.e+-]+) m", summary)
    if steps is None or dev is None:
        raise SystemExit(f"error: the run's summary does not say its rate and deviation: {summary!r}")
    return (f"about {rate:.0f} steps/s in the output above\n(the spawner's summary of that run: {steps.group(1)} "
            f"steps/s on average, deviation from the offline simulation\n{dev.group(1)} m:")


def write_listings(n: int = 40, domain: int = 101) -> None:
    """Start the arm as the README's block does, run the README's `ros2` listings against it, and put
    the spawner's console output (up to "graph complete" and the daemon's line), the listings, the
    stamp line and the first call's time into the README."""
    import os
    import queue
    import signal
    import tempfile
    import threading
    tmp = Path(tempfile.mkdtemp(prefix="softarm-docs-"))
    run_dir = tmp / "inspect40"
    spawn = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "spawn.py"), "--n", str(n), "--duration", "0",
                              "--domain-id", str(domain), "--out", str(run_dir)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: queue.Queue = queue.Queue()

    def pump():
        for line in spawn.stdout:
            lines.put(line)
        lines.put(None)
    threading.Thread(target=pump, daemon=True).start()
    env = dict(os.environ)
    head = []
    try:
        while True:
            line = lines.get(timeout=300)
            if line is None:
                raise SystemExit(f"error: the arm did not start (spawn.py exit status {spawn.wait()})")
            head.append(line.rstrip("\n"))
            m = re.match(r"export (\w+)=(.*)", line.strip())
            if m:
                env[m.group(1)] = m.group(2).strip("'")
            if line.startswith("graph complete after"):
                break
        try:                       # the spawner's line saying its daemon runs comes once it answers
            line = lines.get(timeout=30)
            if line and line.startswith("ros2 daemon"):
                head.append(line.rstrip("\n"))
        except queue.Empty:
            pass
        # the listings at once after that line (no pause): the first call's time is what a script
        # that waits for the line gets
        ros2 = str(Path(sys.executable).parent / "ros2")
        outs = {}
        for cmd in (["node", "list"], ["topic", "list", "-t"]):
            t0 = time.monotonic()
            r = subprocess.run([ros2, *cmd], env=env, capture_output=True, text=True, timeout=120)
            outs[" ".join(cmd)] = (r.stdout.splitlines(), time.monotonic() - t0)
        shown_cmds, hz_block = _arm_commands(ros2, env)
    finally:
        os.killpg(spawn.pid, signal.SIGINT)
        spawn.wait(timeout=60)
    tail = []
    while (line := lines.get(timeout=60)) is not None:
        tail.append(line)
    summary = "".join(tail[next((i for i, line in enumerate(tail) if line.startswith("summary:")), len(tail)):])
    readme = ROOT / "README.md"
    text = readme.read_text()
    shown = [h.replace(str(run_dir), "/path/to/checkout/runs/inspect40").replace(str(ROOT), "/path/to/checkout")
             for h in head]
    i = text.find(SPAWN_BLOCK)
    if i < 0:
        raise SystemExit("error: README.md: the spawn block of the listings is not where make_docs expects it")
    j = text.index("```", i + len(SPAWN_BLOCK))
    text = text[:i + len(SPAWN_BLOCK)] + "\n".join(shown) + "\n" + text[j:]
    for cmd, (out, wall) in outs.items():
        m = re.search(rf"\$ ros2 {re.escape(cmd)}\n((?:[^\n]+\n)+)\n", text)
        if m is None:
            raise SystemExit(f"error: README.md: no block for `ros2 {cmd}`")
        text = text[:m.start(1)] + "\n".join(_elide(out)) + "\n" + text[m.end(1):]
        print(f"ros2 {cmd}: {len(out)} lines, {wall:.1f} s (first call against the running arm)")
    for cmd, out in shown_cmds.items():
        text = replace_output(text, cmd, out)
    text = replace_output(text, "topic hz /arm/segment_07/state", hz_block)
    if RATE_SENTENCE.search(text) is None:
        raise SystemExit("error: README.md: the sentence quoting the achieved rate is not where make_docs expects it")
    text = RATE_SENTENCE.sub(lambda _: rate_sentence(hz_block, summary), text, count=1)
    date = time.strftime("%Y-%m-%d", time.gmtime())
    first = outs["node list"][1]
    stamp = listings_stamp(date, first)
    m = LISTINGS_STAMP.search(text)
    if m is not None:
        text = text[:m.start()] + stamp + text[m.end():]
    else:
        i = text.find(SPAWN_BLOCK)
        text = text[:i] + stamp + "\n" + text[i:]
    sentence = (f"so the first listing answers at once ({first:.1f} s for the first `ros2 node list` of the "
                f"listings above, `make docs DEMO=1` on {date})")
    if FIRST_CALL.search(text) is None:
        raise SystemExit("error: README.md: the sentence quoting the first call is not where make_docs expects it")
    text = FIRST_CALL.sub(sentence, text, count=1)
    readme.write_text(text)


def layout_mismatch() -> bool:
    """Whether ``docs/foxglove_layout.json`` differs from what ``scripts/foxglove_layout.py`` writes."""
    fl = _script("foxglove_layout")
    return not fl.DEFAULT_OUT.is_file() or fl.DEFAULT_OUT.read_text() != fl.layout_text(40)


def write_layout() -> bool:
    """Write ``docs/foxglove_layout.json`` (N = 40) when it differs; True if it was written."""
    if not layout_mismatch():
        return False
    return _script("foxglove_layout").main([]) == 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demo", action="store_true", help="also run the demo and regenerate its console block")
    ap.add_argument("--listings", action="store_true",
                    help="also start the 40-segment arm and regenerate the README's ros2 node / topic listings")
    a = ap.parse_args(argv)
    for doc, label, old, new in write_quotes():
        print(f"{doc}: {label}: {old} -> {new}")
    for doc, tag in write_tables():
        print(f"{doc}: table {tag} regenerated from its data")
    if write_layout():
        print("docs/foxglove_layout.json: regenerated (scripts/foxglove_layout.py)")
    if a.demo:
        write_demo()
        print("README.md: the demo's console block regenerated")
    if a.listings:
        write_listings()
    return 0


if __name__ == "__main__":
    sys.exit(main())
