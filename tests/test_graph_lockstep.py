"""Lockstep over real DDS reproduces the offline discrete closed loop; the bag holds the run.

Reference: sim.simulate.simulate with the same K and dt (the offline loop x_k+1 = (Ad + Bd K) x_k);
the requirement is max |x_ros - x_offline| <= 1e-9 max |x| over 20 s of sim time for N >= 10.
"""


import numpy as np
import pytest

from graph_fixtures import PY, ROOT, SPAWN, domain_lease, gains_for, node_env, spawned_arm, synthesized_gains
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

    # The bag (default: the aggregate), readable by rosbags: /arm/joint_states holds the whole arm at
    # every step k = 0..K, so the bag alone is the run: x_k and the u_k-1 applied before it.
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    counts = {}
    joints = {}
    with Reader(arm.out_dir / "bag") as r:
        for c, t, raw in r.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
            if c.topic == "/arm/joint_states":
                m = ts.deserialize_cdr(raw, c.msgtype)
                k, rem = divmod(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, 10_000_000)
                assert rem == 0 and t == k * 10_000_000, (k, rem, t)
                joints[k] = m
    assert not any("/segment_" in topic for topic in counts), sorted(counts)
    assert set(counts) == {"/arm/joint_states", "/clock", "/arm/beam_marker", "/diagnostics", "/arm/run_state",
                           "/arm/roster"}, sorted(counts)
    rec = __import__("json").loads((arm.out_dir / "recorder.json").read_text())
    assert rec["record"] == "aggregate"
    # The recorder accounts for every step: what is not in the bag is counted as a gap (from the
    # step stamps). Zero gaps is the aim; the invariant is checked, the gaps are reported.
    assert len(joints) + rec["gaps"].get("/arm/joint_states", 0) == 2001, (len(joints), rec["gaps"])
    assert len(joints) == counts["/arm/joint_states"]    # one message per step, none twice
    assert counts["/clock"] + rec["superseded"].get("/clock", 0) == 2000
    assert s["recorder_gaps"] == rec["total_gaps"] and rec["total_gaps"] <= 0.01 * rec["messages"], rec["gaps"]
    for k, m in joints.items():
        assert list(m.name) == [f"segment_{i:02d}" for i in range(1, 11)] and m.header.frame_id == "arm_base"
        assert np.array_equal(m.position, z["x"][k, :10]) and np.array_equal(m.velocity, z["x"][k, 10:])
        if k == 0:
            assert np.all(np.isnan(m.effort))
        else:
            assert np.array_equal(m.effort, z["u"][k - 1]), k
    # From the one topic: the offline loop (states and commands), when every step is in.
    if len(joints) == 2001:
        X = np.array([np.concatenate([joints[k].position, joints[k].velocity]) for k in range(2001)])
        U = np.array([joints[k].effort for k in range(1, 2001)])
        scale = np.max(np.abs(ref.x))
        assert np.max(np.abs(X - ref.x)) <= 1e-9 * scale
        np.testing.assert_allclose(U, ref.u[:-1], rtol=0, atol=1e-9 * np.abs(ref.u).max())


def test_record_all_keeps_every_segment_topic(tmp_path):
    """``--record all``: the per-segment sensor, state and command of every step too, each counted
    from its sequence numbers, and the aggregate beside them."""
    n, steps = 6, 200
    with spawned_arm(n=n, duration=2.0, gains_dir=None, out_dir=tmp_path / "run",
                     extra_args=("--record", "all", "--no-plot")) as arm:
        rc = arm.wait(200)
    assert rc == 0, arm.output()[1]
    z = np.load(arm.out_dir / "run.npz")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    counts, w3 = {}, {}
    with Reader(arm.out_dir / "bag") as r:
        for c, t, raw in r.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
            if c.topic == "/arm/segment_03/state":
                m = ts.deserialize_cdr(raw, c.msgtype)
                w3[(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) // 10_000_000] = m.position[0]
    rec = __import__("json").loads((arm.out_dir / "recorder.json").read_text())
    assert rec["record"] == "all"
    gaps = rec["gaps"]
    for i in range(1, n + 1):
        for kind in ("sensor", "state"):
            t = f"/arm/segment_{i:02d}/{kind}"
            assert counts[t] + gaps.get(t, 0) == steps, (t, counts[t], gaps.get(t))
        t = f"/arm/segment_{i:02d}/command"
        assert counts[t] + gaps.get(t, 0) >= steps, (t, counts[t], gaps.get(t))   # + the start handshake
    assert counts["/arm/joint_states"] + gaps.get("/arm/joint_states", 0) == steps + 1
    assert "/arm/applied_commands" in counts
    assert w3 and all(w == z["x"][k, 2] for k, w in w3.items())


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


def _tree(path):
    """(relative path, size, mtime) of every file under ``path`` but Python's byte-code caches (the
    nodes import the package from its source): what a run must leave as it found it."""
    return sorted((str(f.relative_to(path)), f.stat().st_size, f.stat().st_mtime_ns)
                  for f in path.rglob("*") if f.is_file() and "__pycache__" not in f.parts)


def test_synthesize_designs_outside_the_source_tree_and_runs(tmp_path):
    """``spawn.py --synthesize`` for an N without shipped gains: a real design (into out/gains_nN),
    a short run on it, and the package's source tree (config included) exactly as before."""
    import shutil
    import subprocess
    from spawner import CONFIG
    from spawner.preflight import default_gains_dir
    # The smallest N from 6 on with neither shipped nor designed gains: this test designs them
    # and removes only what it made.
    n = next(k for k in range(6, 40) if not default_gains_dir(k).exists() and not (CONFIG / f"gains_n{k}").exists())
    made = default_gains_dir(n)
    assert made == ROOT / "out" / f"gains_n{n}"
    pkg = ROOT / "ros2_ws" / "src" / "soft_arm"
    before = _tree(pkg)
    git = shutil.which("git")
    # git's view of the shipped configuration, ignored files included (a gain set written there
    # would be installed by the next make)
    status = ([git, "-C", str(ROOT), "status", "--porcelain", "--ignored", "--", "ros2_ws/src/soft_arm/config"]
              if git and (ROOT / ".git").exists() else None)
    st_before = subprocess.run(status, capture_output=True, text=True).stdout if status else None
    try:
        with domain_lease() as d:
            r = subprocess.run([PY, str(SPAWN), "--n", str(n), "--synthesize", "--duration", "0.5", "--domain-id",
                                str(d), "--probe-timeout", "0", "--out", str(tmp_path / "run"), "--no-bag",
                                "--no-plot"], cwd=ROOT, env=node_env(), capture_output=True, text=True, timeout=200)
        assert r.returncode == 0, r.stderr[-3000:]
        assert (made / "K.npz").exists() and (made / f"segment_{n:02d}.yaml").exists()
        assert "synthesising gains: " in r.stdout and f"--out {made}" in r.stdout, r.stdout[-2000:]
        assert f"gains: {made}: OK" in r.stdout and "status completed" in r.stdout, r.stdout[-2000:]
    finally:
        if made.exists():
            shutil.rmtree(made)
    assert _tree(pkg) == before
    if status:
        assert subprocess.run(status, capture_output=True, text=True).stdout == st_before
