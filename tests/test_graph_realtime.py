"""Real-time mode: the simulator steps at wall-clock rate and accounts for every late command.

The arm runs at 25 Hz with gains written for that rate: a rate the 10-segment graph (and the
recorder) keeps on a 2-core machine with room to spare, so the test is about the clock, not the
machine's speed. (The rate reached with < 1 % late periods is a benchmark, scripts/bench/graph.py,
not a test.)
"""

import numpy as np
import pytest

from graph_fixtures import gains_for, spawned_arm

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]


RATE_HZ = 25.0
DT = 1.0 / RATE_HZ


def test_realtime_runs_at_wall_clock_rate_and_counts_late_periods(tmp_path):
    gains = gains_for(10, tmp_path / "gains", rate_hz=RATE_HZ)
    with spawned_arm(n=10, mode="realtime", duration=3.0, out_dir=tmp_path / "run",
                     gains_dir=gains, extra_args=("--no-plot", "--skip-check")) as arm:
        rc = arm.wait(90)
    out, err = arm.output()
    assert rc == 0, err
    z = np.load(arm.out_dir / "run.npz")
    assert z["u"].shape[0] == 75
    period = np.median(np.diff(z["res_wall"]))
    assert period == pytest.approx(DT, rel=0.2)               # 25 Hz of wall clock
    # Never ahead of the wall clock: step k is resolved no earlier than its tick t0 + (k+1) dt.
    # (Behind it only when the machine is starved of CPU; that shows as late periods.)
    ticks = z["pub_wall"][0] + DT * np.arange(1, 76)
    assert np.all(z["res_wall"] >= ticks - 1e-3)
    assert z["res_wall"][-1] - z["pub_wall"][0] >= 2.999
    s = arm.summary()
    assert s["late_periods"] == int(np.count_nonzero(z["late"] + z["missing"]))
    assert s["late_commands"] == int(z["late"].sum())
    assert s["missing_commands"] == int(z["missing"].sum())
    assert np.all(z["late"] + z["missing"] <= 10)
    assert "summary: N=10 realtime" in out
