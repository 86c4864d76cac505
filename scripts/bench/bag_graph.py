"""Steps/s of a lockstep graph with the recorder writing through rosio.writer or through mcap's Writer.

The recorder node is not changed: for the ``mcap`` runs a ``sitecustomize`` module on the
children's ``PYTHONPATH`` replaces ``rosio.writer.BagWriter`` by ``McapLibraryWriter`` of
``scripts/bench/bag_writer.py`` (the same bag, its records written by ``mcap.writer.Writer``).
Runs alternate between the writers (rosio, mcap, mcap, rosio, ...); each is ``scripts/spawn.py``
with the flags given here, and its ``summary.json`` gives steps/s. Results in JSON (rewritten after every run). Usage::

    python scripts/bench/bag_graph.py --out out/bench_bag_graph --runs 3 --n 40 --duration 5
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SITECUSTOMIZE = f"""
import sys
sys.path.insert(0, {str(ROOT / 'scripts' / 'bench')!r})
import bag_writer
import rosio.writer
rosio.writer.BagWriter = bag_writer.McapLibraryWriter
"""


def _load() -> float:
    return os.getloadavg()[0]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--runs", type=int, default=3, help="runs per writer (default 3)")
    p.add_argument("--n", type=int, default=40)
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--layout", default="one-process")
    p.add_argument("--domain-id", type=int, default=0)
    args = p.parse_args(argv)
    if args.runs < 1:
        print(f"error: --runs={args.runs}: must be >= 1", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory() as site:
        (Path(site) / "sitecustomize.py").write_text(SITECUSTOMIZE)
        for k in range(args.runs):
            # ABBA order: a load that rises or falls during the benchmark favours neither writer
            for writer in (("rosio", "mcap") if k % 2 == 0 else ("mcap", "rosio")):
                env = dict(os.environ)
                if writer == "mcap":
                    env["PYTHONPATH"] = os.pathsep.join([site] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
                out = args.out / f"{writer}_{k}"
                load = _load()
                t0 = time.time()
                r = subprocess.run([sys.executable, str(ROOT / "scripts" / "spawn.py"), "--n", str(args.n),
                                    "--duration", str(args.duration), "--layout", args.layout, "--no-plot",
                                    "--quiet", "--domain-id", str(args.domain_id), "--out", str(out), "--overwrite"],
                                   cwd=ROOT, env=env, capture_output=True, text=True)
                row = {"writer": writer, "run": k, "rc": r.returncode, "load_before": load, "wall_s": time.time() - t0}
                try:
                    s = json.loads((out / "summary.json").read_text())
                    rec = json.loads((out / "recorder.json").read_text())
                    row.update(steps_per_s=s.get("steps_per_s"), steps=s.get("steps"),
                               bag_messages=rec.get("bag_messages"), recorder_gaps=rec.get("total_gaps"),
                               library=_header_library(out / "bag" / "bag_0.mcap"))
                except (OSError, ValueError) as e:
                    row["error"] = f"{e}; stderr: {r.stderr.strip()[-300:]}"
                results.append(row)
                print(json.dumps(row), flush=True)
                (args.out / "results.json").write_text(json.dumps(results, indent=1))
    for writer in ("rosio", "mcap"):
        v = [r["steps_per_s"] for r in results if r["writer"] == writer and r.get("steps_per_s")]
        if v:
            runs = ", ".join(f"{x:.1f}" for x in v)
            print(f"{writer}: median {statistics.median(v):.1f} steps/s of {len(v)} runs ({runs})")
    return 0


def _header_library(path: Path) -> str:
    """The MCAP header's library field: which writer wrote the bag."""
    from mcap.stream_reader import StreamReader
    with open(path, "rb") as f:
        for rec in StreamReader(f).records:
            return getattr(rec, "library", "")
    return ""


if __name__ == "__main__":
    sys.exit(main())
