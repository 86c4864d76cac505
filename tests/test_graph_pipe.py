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
