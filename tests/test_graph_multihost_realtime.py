"""Real time across three test hosts (network namespaces): N = 10 at 20 Hz for 20 s of wall clock.

Host ``sim`` runs the simulator and the recorder, ``a`` segments 1-5, ``b`` segments 6-10, shared
memory off (every message between hosts crosses a veth link). 20 Hz is the rate this graph
sustains on a 2-core machine that runs all three hosts (BENCHMARKS.md, "Real time at N = 10 across
three hosts": 0 of 400 periods late at 20 Hz, 1.6 % at 25 Hz, 17 % at 50 Hz on the quiet machine).
The gains are designed for that rate (the hand-made stable set of ``graph_fixtures`` written with
its control rate, so the plan's ``rate`` and the gains agree). Pass: every host exits 0, the clock
holds, nobody is declared dead, nothing is missing, and most periods get every command (a loop
whose links broke would hold them all). How few are late is the benchmark's question (a late
period is a fact of the machine as much as of the graph: the 1 % above is
``scripts/bench/multihost_realtime.py`` on a quiet machine); the load average is printed.
Skipped with a one-line reason where namespaces cannot be made. A leased domain (``domain_id``).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from graph_fixtures import gains_for
from spawner.netns import available

ROOT = Path(__file__).resolve().parents[1]
_WHY = available()
pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.quiet, pytest.mark.slow, pytest.mark.timeout(400),
              pytest.mark.skipif(bool(_WHY), reason=f"test hosts need network namespaces: {_WHY}")]

# The graph probe looks for other machines' arms on the domain: not the subject here.
SPAWN_ARGS = ["--skip-check", "--no-plot", "--probe-timeout", "0"]

RATE_HZ = 20.0
DURATION_S = 20.0
#: Late periods at most this fraction: a sanity bound that holds beside a CPU hog, not a rate.
MAX_LATE_FRACTION = 0.5


def _gains_at_rate() -> Path:
    from sim.params import ModelSpec
    spec = ModelSpec(n=10)
    name = f"handmade_n10_{RATE_HZ:g}hz_{spec.hash[7:19]}"
    out = Path(tempfile.gettempdir()) / f"softarm-test-gains-{os.getuid()}" / name
    return gains_for(10, out, rate_hz=RATE_HZ)


# The 10.213.X.0/24 subnet is this module's own (fixed namespace names, one netns module at a time);
# X is not the DDS domain, which is leased (the domain_id fixture) and written into the plan.
def test_three_hosts_real_time_20hz_keeps_its_clock_and_its_commands(tmp_path, domain_id):
    from spawner.netns import run_plan
    gains = _gains_at_rate()
    d = {"n": 10, "hosts": {"sim": {"address": "10.213.80.1", "simulator": True, "recorder": True},
                            "a": {"address": "10.213.80.2", "segments": "1-5"},
                            "b": {"address": "10.213.80.3", "segments": "6-10"}},
         "mode": "realtime", "rate": RATE_HZ, "duration": DURATION_S, "domain_id": domain_id, "gains": str(gains)}
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump(d, sort_keys=False))
    out = tmp_path / "run"
    load_before = os.getloadavg()
    r = run_plan(plan, out, order=["a", "b", "sim"], spawn_args=SPAWN_ARGS)
    load_after = os.getloadavg()
    assert r["status"] == {"sim": 0, "a": 0, "b": 0}, r
    assert r["left_running"] == {"sim": 0, "a": 0, "b": 0}, r
    z = np.load(out / "sim" / "run.npz")
    steps = int(z["u"].shape[0])
    assert steps == int(RATE_HZ * DURATION_S)
    s = json.loads((out / "sim" / "summary.json").read_text())
    assert s["status"] == "completed", s["status"]
    # docs/GRAPH.md "Counters": a late period is a tick with a held command (overruns excluded).
    late = int(np.count_nonzero(z["late"][~z["overrun"]]))
    assert s["late_periods"] == late and s["overruns"] == int(z["overrun"].sum())
    assert s["segments_declared_dead"] == [] and s["missing_commands"] == 0
    # Wall clock: the run spans its duration (real time, not faster).
    assert z["res_wall"][steps - 1] - z["pub_wall"][0] >= DURATION_S - 2.0 / RATE_HZ
    print(f"real time across 3 hosts: {late} of {steps} periods late, load average {load_before[0]:.2f} -> "
          f"{load_after[0]:.2f}")
    assert late < MAX_LATE_FRACTION * steps, (
        f"{late} of {steps} periods late ({late / steps:.2%}; at most {MAX_LATE_FRACTION:.0%}), "
        f"late commands {s['late_commands']}, missing {s['missing_commands']}; load average before "
        f"{load_before[0]:.2f} / after {load_after[0]:.2f} on {os.cpu_count()} cores")
