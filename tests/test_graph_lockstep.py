"""Lockstep over real DDS reproduces the offline discrete closed loop; the bag holds the run.

Reference: sim.simulate.simulate with the same K and dt (the offline loop x_k+1 = (Ad + Bd K) x_k);
the requirement is max |x_ros - x_offline| <= 1e-9 max |x| over 20 s of sim time for N >= 10.
"""


import numpy as np
import pytest

from graph_fixtures import gains_for, spawned_arm, synthesized_gains
from sim.params import ModelSpec
from sim.simulate import simulate
from synthesis.gains import read_gain_dir

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]


def _offline_deviation(out_dir, gains_dir, n):
    z = np.load(out_dir / "run.npz")
    K = read_gain_dir(gains_dir, n=n).K
    steps = z["u"].shape[0]
    ref = simulate(ModelSpec(n=n), K, dt=float(z["dt"]), T=steps * float(z["dt"]))
    x = z["x"]
    assert x.shape == ref.x.shape
    return float(np.max(np.abs(x - ref.x)) / np.max(np.abs(ref.x))), z, ref


def test_lockstep_matches_offline_loop_n10_20s(tmp_path):
    gains = synthesized_gains(10)
    with spawned_arm(n=10, duration=20.0, gains_dir=gains, out_dir=tmp_path / "run") as arm:
        rc = arm.wait(200)
    out, err = arm.output()
    assert rc == 0, err
    rel, z, ref = _offline_deviation(arm.out_dir, gains, 10)
    assert z["u"].shape[0] == 2000
    assert rel <= 1e-9, rel
    # The graph really closed the loop: commands equal K x_k of the offline run.
    np.testing.assert_allclose(z["u"], ref.u[:-1], rtol=0, atol=1e-9 * np.abs(ref.u).max())
    assert np.abs(z["u"]).max() > 1.0
    s = arm.summary()
    assert s["rel_dev_offline"] <= 1e-9 and s["late_periods"] == 0 and s["missing_commands"] == 0
    assert s["tip_settling_s"] == pytest.approx(ref.settling_time(), abs=1e-12)
    assert "summary: N=10 lockstep" in out

    # The bag: readable by rosbags, every sensor, state and command of every step.
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    counts = {}
    w3 = {}
    applied = {}
    with Reader(arm.out_dir / "bag") as r:
        for c, t, raw in r.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
            if c.topic in ("/arm/segment_03/state", "/arm/applied_commands"):
                m = ts.deserialize_cdr(raw, c.msgtype)
                k = (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) // 10_000_000
                if c.topic == "/arm/applied_commands":
                    applied[k] = m
                else:
                    w3[k] = m.position[0]
    # The recorder (its own process) accounts for every sample: what is not in the bag is counted
    # as a gap from the publication sequence numbers. Zero gaps is the aim, not yet met on a loaded
    # machine (BENCHMARKS.md "Recorder"): the invariant is checked, the gaps are reported.
    rec = __import__("json").loads((arm.out_dir / "recorder.json").read_text())
    gaps = rec["gaps"]
    for i in range(1, 11):
        for kind in ("sensor", "state"):
            t = f"/arm/segment_{i:02d}/{kind}"
            assert counts[t] + gaps.get(t, 0) == 2000, (t, counts[t], gaps.get(t))
        t = f"/arm/segment_{i:02d}/command"
        assert counts[t] + gaps.get(t, 0) >= 2000, (t, counts[t], gaps.get(t))   # + the start handshake
    assert counts["/clock"] + rec["superseded"].get("/clock", 0) == 2000
    assert s["recorder_gaps"] == rec["total_gaps"] and rec["total_gaps"] <= 0.01 * rec["messages"], rec["gaps"]
    for k, w in w3.items():
        assert w == z["x"][k, 2]
    # With each marker (every 10 steps) the simulator names what it applied over the step before.
    # Steps 0, 10, .., 1990; keep-last 1: a sample can only be missing if the recorder counted it superseded.
    assert set(applied) <= set(range(0, 2000, 10)), sorted(applied)[:5]
    assert len(applied) + rec["superseded"].get("/arm/applied_commands", 0) == 200
    for k, m in applied.items():
        assert list(m.name) == [f"segment_{i:02d}" for i in range(1, 11)]
        assert np.array_equal(m.position, z["x"][k, :10]) and np.array_equal(m.velocity, z["x"][k, 10:])
        if k == 0:
            assert np.all(np.isnan(m.effort))
        else:
            assert np.array_equal(m.effort, z["u"][k - 1]), k


@pytest.mark.quick
def test_lockstep_one_process_layout_matches_offline_loop(tmp_path):
    gains = gains_for(12)
    with spawned_arm(n=12, duration=5.0, gains_dir=None, out_dir=tmp_path / "run",
                     extra_args=("--layout", "one-process", "--no-bag", "--no-plot")) as arm:
        rc = arm.wait(200)
    out, err = arm.output()
    assert rc == 0, err
    rel, z, _ = _offline_deviation(arm.out_dir, gains, 12)
    assert rel <= 1e-9 and z["u"].shape[0] == 500
    assert "one-process" in out
    assert len(list((arm.out_dir / "stats").glob("segment_*.json"))) == 12
