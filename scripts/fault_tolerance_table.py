"""Markdown table of the fault scenarios from gain directories' report.json (docs/FAULT_TOLERANCE.md).

    .venv/bin/python scripts/fault_tolerance_table.py out/ft/n4 out/ft/n6 ...

The rows are :func:`synthesis.fault_tables.scenario_row` (what each cell holds is said there).
Not part of ``make docs``: its inputs are designs made for the table (``python -m synthesis --n N
--out out/ft/nN``, minutes each), not shipped data; paste its output into the document.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from synthesis.fault_tables import SCENARIO_HEADER, scenario_row  # noqa: E402

if __name__ == "__main__":
    print(SCENARIO_HEADER)
    for d in sys.argv[1:]:
        print(scenario_row(d))
