"""docs/NONLINEAR.md's envelope tables against the committed envelope data and the command that prints
them (``scripts/nonlinear_envelope.py --plot ... --tables-only``), so that a table cannot drift from its data."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = [ROOT / "scripts" / "bench" / "results" / f"nonlinear_envelope_n40{s}.jsonl" for s in ("", "_clamped")]


def _printed(tmp_path, *data):
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "nonlinear_envelope.py"), "--plot", *map(str, data),
                        "--tables-only"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return [line for line in r.stdout.splitlines() if line.startswith("|")]


def test_envelope_tables_equal_the_committed_data(tmp_path):
    rows = _printed(tmp_path, *DATA)
    # 2 designs x 3 environments x 3 E x 3 u_max tip-load rows, 2 x 3 paper-shape rows, 2 headers each
    assert len(rows) == 54 + 6 + 4
    doc = (ROOT / "docs" / "NONLINEAR.md").read_text().splitlines()
    missing = [r for r in rows if r not in doc]
    assert missing == [], missing[:3]


def test_a_changed_case_changes_the_table(tmp_path):
    import json
    lines = DATA[1].read_text().splitlines()
    r = json.loads(lines[0])
    assert r["cosserat"]["settling_status"] == "settled"
    r["cosserat"]["tip_settling_s"] += 0.1
    moved = tmp_path / "moved.jsonl"
    moved.write_text("\n".join([json.dumps(r), *lines[1:]]) + "\n")
    doc = (ROOT / "docs" / "NONLINEAR.md").read_text().splitlines()
    assert [x for x in _printed(tmp_path, DATA[0], moved) if x not in doc] != []
