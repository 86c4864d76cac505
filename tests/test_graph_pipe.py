"""``spawn.py ... | head -1``: the reader of stdout goes away; the run still ends with its summary."""

import json
import subprocess

import pytest

from graph_fixtures import PY, ROOT, SPAWN, gains_for, node_env

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]


def test_a_run_piped_into_head_ends_normally(tmp_path, domain_id):
    out = tmp_path / "run"
    spawn = subprocess.Popen([PY, str(SPAWN), "--n", "4", "--gains", str(gains_for(4)), "--duration", "1",
                              "--domain-id", str(domain_id), "--out", str(out), "--no-bag", "--no-plot",
                              "--skip-check"],
                             cwd=ROOT, env=node_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = spawn.stdout.readline()            # `| head -1`
    spawn.stdout.close()
    err = spawn.stderr.read()
    spawn.wait(timeout=150)
    assert first.startswith(b"# graph"), (first, err.decode()[-2000:])
    assert spawn.returncode == 0, err.decode()[-2000:]
    assert b"BrokenPipe" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["steps"] == 100


def test_synthesize_into_a_pipe_that_closes_still_designs_and_runs(tmp_path, domain_id):
    """``spawn.py --synthesize ... 2>&1 | head -2``: the design's progress and the spawner's lines share
    the pipe; the reader goes away during the design, and the design, the run and its summary still
    complete (the synthesis child wrote into the closed pipe itself, and died of it, before)."""
    import shutil
    from spawner import CONFIG
    from spawner.preflight import default_gains_dir
    n = next(k for k in range(5, 40) if not default_gains_dir(k).exists() and not (CONFIG / f"gains_n{k}").exists())
    made = default_gains_dir(n)
    out = tmp_path / "run"
    try:
        spawn = subprocess.Popen([PY, str(SPAWN), "--n", str(n), "--synthesize", "--duration", "0.5",
                                  "--domain-id", str(domain_id), "--probe-timeout", "0", "--out", str(out),
                                  "--no-bag", "--no-plot"],
                                 cwd=ROOT, env=node_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        first = [spawn.stdout.readline(), spawn.stdout.readline()]      # `2>&1 | head -2`
        spawn.stdout.close()
        spawn.wait(timeout=170)
        assert first[0].startswith(b"synthesising gains: "), first
        assert spawn.returncode == 0
        assert (made / "K.npz").exists()
        s = json.loads((out / "summary.json").read_text())
        assert s["status"] == "completed" and s["steps"] == 50
    finally:
        if made.exists():
            shutil.rmtree(made)
