#!/usr/bin/env python3
"""``make docs``: regenerate what the README and the docs quote from a design or a run.

    python scripts/make_docs.py            # the figures quoted from designs' data (quick)
    python scripts/make_docs.py --demo     # also the `make demo` console block (runs the demo, ~4 min)
    python scripts/make_docs.py --listings # also the `ros2 node list` / `ros2 topic list -t` blocks (N = 40)

Each quoted figure (:data:`QUOTES`) is read from its source file and written into the document
where its pattern matches; ``tests/test_docs.py`` fails when a document and its source disagree.
With ``--demo`` the console block after "Output of `make demo`" is replaced by the output of a
fresh run, with the date and the machine it ran on.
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

#: (document, label, source JSON, key path, format, regex whose group 1 is the quoted figure).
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
    ("README.md", "fault demo: recovery after the kick", "docs/data/fault_demo.json",
     ("runs", "reconfigure", "recovered_after_s"), ".2f",
     r"the\s+tip is back within 5 % of the kick's peak ([0-9.]+) s after the kick"),
]


def _get(data, path):
    for k in path:
        data = data[k]
    return data


def quoted_values() -> dict:
    """document -> [(label, the figure as it must appear)]."""
    out = {}
    for doc, label, src, path, fmt, _ in QUOTES:
        value = _get(json.loads((ROOT / src).read_text()), path)
        out.setdefault(doc, []).append((label, format(value, fmt)))
    return out


def mismatches() -> list:
    """(document, label, quoted, source value) of every quote whose document disagrees with its source
    (quoted None: the pattern is not found)."""
    out = []
    for doc, label, src, path, fmt, pattern in QUOTES:
        want = format(_get(json.loads((ROOT / src).read_text()), path), fmt)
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
        new = format(_get(json.loads((ROOT / src).read_text()), path), fmt)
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


def write_listings(n: int = 40, domain: int = 101) -> None:
    """Start the arm, run the README's `ros2` listings against it, put their output in the README."""
    import os
    import signal
    import tempfile
    tmp = Path(tempfile.mkdtemp(prefix="softarm-docs-"))
    spawn = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "spawn.py"), "--n", str(n), "--duration", "0",
                              "--domain-id", str(domain), "--out", str(tmp / "inspect40")], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    env = dict(os.environ)
    try:
        for line in spawn.stdout:
            m = re.match(r"export (\w+)=(.*)", line.strip())
            if m:
                env[m.group(1)] = m.group(2).strip("'")
            if line.startswith("graph complete after"):
                break
        else:
            raise SystemExit(f"error: the arm did not start (spawn.py exit status {spawn.wait()})")
        time.sleep(6.0)          # a person pasting the export lines; the spawner's daemon settles meanwhile
        ros2 = str(Path(sys.executable).parent / "ros2")
        outs = {}
        for cmd in (["node", "list"], ["topic", "list", "-t"]):
            t0 = time.monotonic()
            r = subprocess.run([ros2, *cmd], env=env, capture_output=True, text=True, timeout=120)
            outs[" ".join(cmd)] = (r.stdout.splitlines(), time.monotonic() - t0)
    finally:
        os.killpg(spawn.pid, signal.SIGINT)
        spawn.wait(timeout=60)
    readme = ROOT / "README.md"
    text = readme.read_text()
    for cmd, (lines, wall) in outs.items():
        m = re.search(rf"\$ ros2 {re.escape(cmd)}\n((?:[^\n]+\n)+)\n", text)
        if m is None:
            raise SystemExit(f"error: README.md: no block for `ros2 {cmd}`")
        text = text[:m.start(1)] + "\n".join(_elide(lines)) + "\n" + text[m.end(1):]
        print(f"ros2 {cmd}: {len(lines)} lines, {wall:.1f} s (first call against the running arm)")
    readme.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demo", action="store_true", help="also run the demo and regenerate its console block")
    ap.add_argument("--listings", action="store_true",
                    help="also start the 40-segment arm and regenerate the README's ros2 node / topic listings")
    a = ap.parse_args(argv)
    for doc, label, old, new in write_quotes():
        print(f"{doc}: {label}: {old} -> {new}")
    from synthesis.fault_tables import LIMITS_DOC, write_limits_table   # numpy and scipy: main() only
    if write_limits_table(ROOT):
        print(f"{LIMITS_DOC}: the table of fault-tolerant design limits regenerated from its data")
    if a.demo:
        write_demo()
        print("README.md: the demo's console block regenerated")
    if a.listings:
        write_listings()
    return 0


if __name__ == "__main__":
    sys.exit(main())
