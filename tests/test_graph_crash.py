"""A node that crashes says so: exit status 1 with its traceback in the log, and the spawner's
status 1 naming it; a refused start is 2, a clean stop 0.

The crash is real: a ``sitecustomize`` module on the children's ``PYTHONPATH`` replaces one
method of the node's ROS-free core with one that raises, in the process whose command line
holds ``SOFTARM_CRASH``.
"""

import json
import subprocess
import sys
import textwrap

import pytest

from graph_fixtures import PY, ROOT, SPAWN, gains_for, node_env

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]

SITECUSTOMIZE = textwrap.dedent('''
    import os, sys
    _who = os.environ.get("SOFTARM_CRASH", "")
    with open("/proc/self/cmdline", "rb") as _f:
        _argv = _f.read().decode(errors="replace").split(chr(0))
    if _who and any(_who in a for a in _argv):
        import importlib.abc, importlib.machinery

        def _patch(mod):
            if mod.__name__ == "arm.segment":
                def boom(self, *args):
                    raise ZeroDivisionError("injected crash in the sensor callback")
                mod.SegmentCore.on_sensor = boom
            elif mod.__name__ == "arm.simulator_core":
                def boom(self, *args):
                    raise ZeroDivisionError("injected crash in the simulator step")
                mod.SimulatorCore.advance = boom

        class _Finder(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path, target=None):
                if name not in ("arm.segment", "arm.simulator_core"):
                    return None
                spec = importlib.machinery.PathFinder.find_spec(name, path)
                loader = spec.loader
                orig = loader.exec_module

                def exec_module(module):
                    orig(module)
                    _patch(module)
                loader.exec_module = exec_module
                return spec
        sys.meta_path.insert(0, _Finder())
''')


@pytest.fixture()
def crash_env(tmp_path):
    d = tmp_path / "site"
    d.mkdir()
    (d / "sitecustomize.py").write_text(SITECUSTOMIZE)

    def env(who):
        e = node_env({"SOFTARM_CRASH": who})
        e["PYTHONPATH"] = f"{d}:{e['PYTHONPATH']}"
        return e
    return env


def _spawn(out, env, domain):
    return subprocess.run([PY, str(SPAWN), "--n", "4", "--gains", str(gains_for(4)), "--skip-check",
                           "--duration", "3", "--domain-id", str(domain), "--out", str(out), "--no-plot",
                           "--start-timeout", "60", "--command-timeout", "1.0", "--neighbour-timeout", "0.5"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)


def test_a_crashing_segment_exits_1_and_the_spawner_names_it(tmp_path, crash_env, domain_id):
    out = tmp_path / "run"
    r = _spawn(out, crash_env("segment_03"), domain_id)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "segment_03" in r.stderr and "status [1]" in r.stderr, r.stderr[-2000:]
    log = (out / "logs" / "segment_03.log").read_text()
    assert "Traceback" in log and "injected crash in the sensor callback" in log
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "segment_03" in s["reason"]
    for other in ("segment_01", "segment_02", "segment_04"):
        assert "Traceback" not in (out / "logs" / f"{other}.log").read_text()


def test_a_crashing_simulator_exits_1_and_the_spawner_says_so(tmp_path, crash_env, domain_id):
    out = tmp_path / "run"
    r = _spawn(out, crash_env("soft_arm.beam_simulator"), domain_id)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "beam_simulator" in r.stderr and "status 1" in r.stderr
    log = (out / "logs" / "beam_simulator.log").read_text()
    assert "Traceback" in log and "injected crash in the simulator step" in log
    s = json.loads((out / "summary.json").read_text())
    assert s["status"].startswith("failed") and "beam_simulator" in s["reason"]


def test_segments_grammar_is_checked_by_argparse(capsys):
    sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "soft_arm"))
    from soft_arm.segment_node import main, parse_segments
    # argparse refuses before any ROS start: the node's own main, in this process.
    for bad in ("x", "3-1", "0", "1,,2", "2-"):
        with pytest.raises(SystemExit) as e:
            main(["segment_node", "--segments", bad, "--n", "10"])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "--segments" in err and "Traceback" not in err, (bad, err)
    # The same through the command (exit status 2 from the process).
    r = subprocess.run([PY, "-m", "soft_arm.segment_node", "--segments", "1-12", "--n", "10"], cwd=ROOT,
                       env=node_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "beyond --n 10" in r.stderr
    assert parse_segments("3") == [3] and parse_segments("1,3,6-8") == [1, 3, 6, 7, 8]
    assert parse_segments("1-40") == list(range(1, 41))
