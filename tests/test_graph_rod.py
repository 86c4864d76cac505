"""The node graph on the Cosserat rod: lockstep equals ``python -m sim simulate --plant cosserat``.

The simulator node steps the same plant (``sim.plant.make_plant``) as the offline command, so a
lockstep run and the command with the same gains, initial shape and horizon agree to round-off
(<= 1e-9 relative), and the summary's offline replay runs on the rod too.
"""

import subprocess
import sys

import numpy as np
import pytest

from graph_fixtures import ROOT, gains_for, node_env, spawned_arm

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]


def test_lockstep_on_the_rod_equals_sim_simulate(tmp_path, rod_compiled):
    n, T = 10, 2.0
    gains = gains_for(n)
    flags = ["--plant", "cosserat", "--initial-condition", "tip-load", "--amplitude", "0.01"]
    with spawned_arm(n=n, duration=T, gains_dir=gains, out_dir=tmp_path / "run",
                     extra_args=("--skip-check", *flags)) as arm:
        rc = arm.wait(250)
    out, err = arm.output()
    assert rc == 0, err
    r = subprocess.run([sys.executable, "-m", "sim", "simulate", "--n", str(n), "--K", str(gains), "--T", str(T),
                        "--out", str(tmp_path / "off.npz"), *flags], cwd=ROOT, env=node_env(), capture_output=True,
                       text=True, timeout=200)
    assert r.returncode == 0, r.stderr
    z, off = np.load(arm.out_dir / "run.npz"), np.load(tmp_path / "off.npz")
    assert '"kind": "cosserat"' in str(z["plant"]) and '"kind": "cosserat"' in str(off["plant"])
    assert z["x"].shape == off["x"].shape == (201, 2 * n)
    rel = np.max(np.abs(z["x"] - off["x"])) / np.max(np.abs(off["x"]))
    assert rel <= 1e-9, rel
    assert np.abs(z["u"]).max() > 0.05            # the loop was closed by the segments
    s = arm.summary()
    assert s["status"] == "completed" and s["rel_dev_offline"] <= 1e-9
