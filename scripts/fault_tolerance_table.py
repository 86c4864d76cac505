"""The tables of docs/FAULT_TOLERANCE.md from the designs' reports and the studies' JSON lines.

    .venv/bin/python scripts/fault_tolerance_table.py out/ft/n4 out/ft/n6 ...          # print the table
    .venv/bin/python scripts/fault_tolerance_table.py --save docs/data/fault_tolerance out/ft/n4 ...

A source is a gain directory (its ``report.json``) or the file ``--save`` wrote from one: the
report's fields the table reads (:data:`KEPT`), the scenario rows cut to the columns the table
uses, and the date it was saved. ``scripts/make_docs.py`` builds the document's tables from the
saved files and ``tests/test_docs.py`` compares them, so the committed data is what the document
quotes. Every figure is read from report.json, which holds the figures recomputed from the final
matrices (``python -m synthesis check DIR --full`` re-derives them). Settling has the project's
three states (``sim.simulate.settling_text``): seconds, "not settled within T s" or "unstable";
a scenario counts as slower than 5 s in the last two states too.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.atomic import atomic_file  # noqa: E402
from sim.simulate import settling_text  # noqa: E402

#: report.json's top-level fields a saved source keeps (besides the cut scenario rows and options).
KEPT = ("n", "rate_hz", "damping", "damping_model", "bc", "method", "e_range", "tip_settling_s", "settling_status",
        "horizon_s", "wall_time_s", "method_wall_time_s", "fault_tolerance", "model_hash", "command", "versions")
#: The columns of a scenario row the tables read.
SCENARIO_KEPT = ("name", "kind", "dead", "e_factor", "required", "rho", "rho_no_reconfig", "settling_status",
                 "tip_settling_s", "settling_status_no_reconfig", "tip_settling_no_reconfig_s", "horizon_s")


def load(src) -> dict:
    """A report (a gain directory's report.json, or a report.json / saved JSON file)."""
    p = Path(src)
    return json.loads((p / "report.json" if p.is_dir() else p).read_text())


def slim(report: dict, source: str) -> dict:
    """What the tables need of a report, with where it came from and when it was saved."""
    opts = report.get("options", {})
    return {**{k: report[k] for k in KEPT if k in report},
            "scenarios": [{k: s[k] for k in SCENARIO_KEPT if k in s} for s in report["scenarios"]],
            "options": {"settle_design_wall_time_s": opts.get("settle_design_wall_time_s"),
                        "fault_tolerant": {"wall_time_s": opts.get("fault_tolerant", {}).get("wall_time_s")}},
            "saved_from": source, "saved": time.strftime("%Y-%m-%d", time.gmtime())}


def _slow(status, ts) -> bool:
    """Slower than 5 s: a settled time above it, or not settled within the horizon, or unstable."""
    return status != "settled" or ts is None or ts > 5.0


def _settling(d) -> str:
    """The three-state settling of a report row or worst-settling dict, as the CLI prints it."""
    return settling_text(d).removesuffix(" s") if d.get("settling_status") == "settled" else settling_text(d)


def _scenario_settling(s, suffix=""):
    """(status, seconds) of a scenario row; a report written before the status keys has the time alone."""
    ts = s[f"tip_settling{suffix}_s"]
    return s.get("settling_status" + suffix, "settled" if ts is not None else "unstable"), ts


def row(src) -> str:
    """The design table's row of one design (a gain directory or a saved source)."""
    r = load(src)
    ft = r["fault_tolerance"]
    sc = r["scenarios"]
    one = max((s for s in sc if s["kind"] == "dead" and s["e_factor"] == 1.0), key=lambda s: s["rho_no_reconfig"])
    ref = ft.get("tip_settling_reference_s")
    ws, ws0 = dict(ft["worst_tip_settling"]), dict(ft["worst_tip_settling_no_reconfig"])
    for w in (ws, ws0):
        w.setdefault("settling_status", "settled")
    n_slow = sum(1 for s in sc if _slow(*_scenario_settling(s)))
    n_slow0 = sum(1 for s in sc if _slow(*_scenario_settling(s, "_no_reconfig")))
    pair = ft.get("worst_pair")
    pair0 = ft.get("worst_pair_no_reconfig")
    damping = f"{r['damping']:g}" if r["damping"] else "0"
    nominal = dict(r, settling_status=r.get("settling_status", "settled"))
    return (f"| {r['n']} | {r['rate_hz']:g} | {damping} | {one['rho_no_reconfig']:.4f} | "
            f"{ft['worst_required_no_reconfig']['rho']:.5f} ({ft['worst_required_no_reconfig']['name']}) | "
            f"**{ft['worst_required']['rho']:.5f}** ({ft['worst_required']['name']}) | "
            f"{_settling(nominal)}" + (f" / {ref:.2f}" if ref else " / -") + " | "
            f"{_settling(ws0)} ({n_slow0}) | {_settling(ws)} ({n_slow}) | "
            + (f"{pair0['rho']:.4f} / {pair['rho']:.4f}" if pair else "-") + " | "
            f"{r['options'].get('settle_design_wall_time_s') or float('nan'):.1f} + "
            f"{r['options']['fault_tolerant']['wall_time_s']:.1f} | {r['wall_time_s']:.1f} |")


HEADER = ("| N | rate (Hz) | damping (s) | worst one dead, E x1, before | worst required, before | "
          "worst required, after | nominal settling / reference (s) | worst post-failure settling before "
          "(scenarios > 5 s) | after (> 5 s) | worst pair before / after | design s (settle + fallback) | "
          "CLI wall s |\n|---:|---:|---:|---:|---|---|---:|---:|---:|---:|---:|---:|")


def design_table(srcs) -> str:
    return HEADER + "\n" + "\n".join(row(s) for s in srcs)


def _lines(path) -> list:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def sweep_table(path) -> str:
    """The table of ``scripts/bench/fault_tolerance_study.py sweep`` (its JSON lines in ``path``)."""
    out = ["| N | worst required, before | worst required, after | nominal settling after / settle design (s) | "
           "slowest post-failure settling after (s) | CPU s (design, table, settle reference) |",
           "|---:|---|---|---:|---:|---:|"]
    for r in _lines(path):
        w, b, p = r["worst"], r["before"], r["worst_post"]
        out.append(f"| {r['n']} | {b['rho']:.5f} ({b['name']}) | {w['rho']:.5f} ({w['name']})"
                   + ("" if r["ok"] else ": **misses 0.999**") + f" | {r['settle']:.2f} / {r['settle_ref']:.2f} | "
                   f"{_settling(p)} ({p['name']}) | {r['cpu_s']:.1f} |")
    return "\n".join(out)


def compare_table(path, design_srcs) -> str:
    """``fault_tolerance_study.py compare`` (one robust K, JSON lines in ``path``) beside the designs
    with fallback rows (``design_srcs``, by N)."""
    designs = {load(s)["n"]: load(s) for s in design_srcs}
    out = ["| N | one robust K: worst required | its nominal settling (s) | its slowest post-failure settling (s) | "
           "fallback rows: worst required | nominal settling (s) | slowest post-failure settling (s) |",
           "|---:|---|---:|---:|---|---:|---:|"]
    for r in _lines(path):
        w = r["worst"]
        robust = f"{w['rho']:.5f} ({w['name']})"
        if not r["ok"]:
            robust += ": **misses 0.999**"
        elif r["rounds"] == 0:
            robust += ", the settle K: nothing to do"
        d = designs[r["n"]]
        ft = d["fault_tolerance"]
        out.append(f"| {r['n']} | {robust} | {r['nominal_settling_s']:.2f} | "
                   f"{_settling(r['worst_post_failure_settling'])} | {ft['worst_required']['rho']:.5f} "
                   f"({ft['worst_required']['name']}) | "
                   f"{_settling(dict(d, settling_status=d.get('settling_status', 'settled')))} | "
                   f"{_settling(ft['worst_tip_settling'])} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--save", metavar="DIR", help="write each source's table fields to DIR/nN.json")
    ap.add_argument("src", nargs="+", help="gain directories or saved sources")
    a = ap.parse_args(argv)
    if a.save:
        out = Path(a.save)
        out.mkdir(parents=True, exist_ok=True)
        for s in a.src:
            d = slim(load(s), str(s))
            text = (json.dumps(d, indent=1) + "\n").encode()
            atomic_file(out / f"n{d['n']}.json", lambda f: f.write(text))
    print(design_table(a.src))
    return 0


if __name__ == "__main__":
    sys.exit(main())
