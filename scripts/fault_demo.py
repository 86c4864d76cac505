#!/usr/bin/env python3
"""A dead segment, with and without reconfiguration: two real graph runs and their figure.

    python scripts/fault_demo.py --n 10 --out runs/fault_demo --figure docs/figures/fault_tolerance.png \
        --data docs/data/fault_demo.json

Designs (or takes, ``--gains``) a fault-tolerant gain set, picks the segment whose loop without
reconfiguration is the most unstable (``spawner.faults.worst_dead_segment``), and runs the arm
twice over the node graph (lockstep): that segment's process is killed at ``--kill-at`` s of sim
time and the tip kicked at ``--kick-at`` s, once with the neighbours switching to their fallback
rows and once with ``--no-reconfigure`` (they only drop its terms; the simulator's divergence
bound ends that run). Writes ``<out>/fault_demo.json`` and the figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common.atomic import atomic_file  # noqa: E402
from spawner.faults import worst_dead_segment  # noqa: E402


def _spawn(n, gains, out, seg, kill_at, kick_at, duration, domain, extra):
    cmd = [sys.executable, str(ROOT / "scripts" / "spawn.py"), "--n", str(n), "--gains", str(gains),
           "--duration", str(duration), "--domain-id", str(domain), "--out", str(out), "--no-bag",
           "--kill", f"{seg}@{kill_at}", "--kick-at", str(kick_at), *extra]
    print("$ " + " ".join(cmd[1:]), flush=True)
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    print(r.stdout.strip().splitlines()[-6:] and "\n".join(r.stdout.strip().splitlines()[-6:]), flush=True)
    return r.returncode, json.loads((out / "summary.json").read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--gains", default=None, help="gain directory (default: designed into <out>/gains)")
    ap.add_argument("--out", default=str(ROOT / "runs" / "fault_demo"))
    ap.add_argument("--figure", default=None, help="also write the figure here (e.g. docs/figures/fault_tolerance.png)")
    ap.add_argument("--data", default=None,
                    help="also write fault_demo.json here (docs/data/fault_demo.json: what the docs quote)")
    ap.add_argument("--kill-at", type=float, default=1.0)
    ap.add_argument("--kick-at", type=float, default=2.0)
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--domain-id", type=int, default=0)
    ap.add_argument("--replot", action="store_true", help="only redraw the figure from <out>/fault_demo.json")
    a = ap.parse_args(argv)
    if a.replot:
        _figure(Path(a.out), json.loads((Path(a.out) / "fault_demo.json").read_text()), Path(a.figure))
        return 0
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    gains = Path(a.gains) if a.gains else out / "gains"
    if not a.gains and not (gains / "K.npz").exists():
        subprocess.run([sys.executable, "-m", "synthesis", "--n", str(a.n), "--out", str(gains), "--quiet"],
                       cwd=ROOT, check=True)
    seg, rho_no, rho = worst_dead_segment(gains)
    print(f"segment {seg}: one-dead spectral radius {rho:.6f} with the fallback rows, {rho_no:.6f} without", flush=True)
    runs = {}
    for name, extra in (("reconfigure", []), ("no_reconfigure", ["--no-reconfigure"])):
        d = out / name
        if d.exists():
            import shutil
            shutil.rmtree(d)        # this script's own run directory of an earlier call
        rc, s = _spawn(a.n, gains, d, seg, a.kill_at, a.kick_at, a.duration, a.domain_id, extra)
        # The kick's answer as the run's own summary states it (spawner.faults.run_events: from the
        # step the kick was applied at), so that the docs quote the figure the spawner printed.
        kick = next(e for e in s["events"] if e["kind"] == "kick")
        runs[name] = {"exit_status": rc, "status": s["status"], "rel_dev_offline": s.get("rel_dev_offline"),
                      "mode_switches": s.get("mode_switches"), "injected_kills": s.get("injected_kills"),
                      "kick_applied_s": kick["t_s"], "recovery_status": kick["recovery_status"],
                      "recovered_after_s": kick["recovery_s"], "peak_m": kick["peak_m"],
                      "horizon_s": kick["horizon_s"]}
    result = {"n": a.n, "gains": str(gains), "segment": seg, "rho_one_dead": rho, "rho_one_dead_no_reconfig": rho_no,
              "kill_at_s": a.kill_at, "kick_at_s": a.kick_at, "runs": runs,
              "command": "python scripts/fault_demo.py " + " ".join(sys.argv[1:] if argv is None else argv)}
    for path in [out / "fault_demo.json"] + ([Path(a.data)] if a.data else []):
        atomic_file(path, lambda f: f.write(json.dumps(result, indent=1).encode()))
    print(json.dumps(runs, indent=1))
    if a.figure:
        _figure(out, result, Path(a.figure))
    return 0


def _figure(out, result, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(12, 4.2), sharey=False)
    seg = result["segment"]
    for ax, (name, title) in zip(axs, (("reconfigure", "neighbours switch to their fallback rows"),
                                       ("no_reconfigure", "--no-reconfigure: neighbours drop its terms"))):
        z = np.load(out / name / "run.npz")
        t, x = z["t"], z["x"]
        n = z["u"].shape[1]
        ax.plot(t, x[:, n - 1], lw=1.0, label=f"tip w_{n}")
        for j in (seg - 1, seg + 1):
            if 1 <= j <= n and j != n:
                ax.plot(t, x[:, j - 1], lw=0.7, alpha=0.7, label=f"w_{j}")
        ax.axvline(result["kill_at_s"], color="k", ls="--", lw=0.8)
        r = result["runs"][name]
        ax.axvline(r.get("kick_applied_s", result["kick_at_s"]), color="tab:red", ls=":", lw=0.8)
        rec = r["recovered_after_s"]
        ax.set_title(f"{title}\n{r['status']}; tip back within 5 % of the kick's peak "
                     + (f"{rec:.2f} s after the kick" if rec is not None else "never"), fontsize=9)
        ax.set_xlabel("sim time t (s)  (dashed: segment killed, dotted: kick)")
        ax.set_ylabel("w (m)")
        ax.set_yscale("symlog", linthresh=1e-3)     # the kick (~1 cm) and a divergence to 10 m alike
        rr = result["runs"]["reconfigure"]
        ax.set_xlim(0, rr["horizon_s"] + rr.get("kick_applied_s", result["kick_at_s"]))
        ax.legend(fontsize=7)
    fig.suptitle(f"N = {result['n']}: segment {seg} killed at {result['kill_at_s']:g} s over the node graph "
                 f"(one-dead spectral radius {result['rho_one_dead']:.4f} with fallback rows, "
                 f"{result['rho_one_dead_no_reconfig']:.4f} without)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_file(path, lambda f: fig.savefig(f, format="png", dpi=90))
    plt.close(fig)
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
