"""One BLAS thread in a node process, and no side effect of importing the soft_arm package.

A node process pins its BLAS when it starts (``soft_arm.runtime.run_node`` calls
``common.blas.pin_blas``), whether numpy loaded before or not; importing ``soft_arm`` (as the
spawner does for ``soft_arm.domain``) changes nothing. Each case runs in a fresh interpreter with
the three thread variables removed from its environment. No ROS graph: ``rclpy.init`` at most, no
node is made.
"""

import json
import os
import subprocess
import sys
from pathlib import Path
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[1]
PKG_SRC = ROOT / "ros2_ws" / "src" / "soft_arm"
VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run_lines(code: str, status: int = 0) -> list:
    env = {k: v for k, v in os.environ.items() if k not in VARS}
    env["PYTHONPATH"] = child_pythonpath()
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == status, r.stderr
    return r.stdout.strip().splitlines()


def _run(code: str, status: int = 0) -> dict:
    return json.loads(_run_lines(code, status)[-1])


REPORT = ("import json, os, sys\n"
          "from threadpoolctl import threadpool_info\n"
          "print(json.dumps({'env': [os.environ.get(v) for v in %r],\n"
          "                  'blas': [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']}),"
          " flush=True)\n"
          % (VARS,))


def test_importing_soft_arm_leaves_blas_alone():
    out = _run("import soft_arm, soft_arm.domain, soft_arm.dds\n" + REPORT)
    assert out["env"] == [None, None, None], out


def test_importing_the_spawner_pins_nothing_and_registers_no_handler():
    """The spawner's modules (every one, the harness and the node package's domain lock included)
    have no import side effect: no BLAS variable or limit, no faulthandler, no SIGUSR1 handler.
    Those happen where a node starts (``soft_arm.runtime.run_node``)."""
    mods = sorted(p.stem for p in (ROOT / "spawner").glob("*.py") if p.stem not in ("__init__", "__main__"))
    assert {"main", "settings", "preflight", "runloop", "harness"} <= set(mods)
    code = ("import faulthandler, json, signal, numpy\n"
            "from threadpoolctl import threadpool_info\n"
            "before = [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
            + "".join(f"import spawner.{m}\n" for m in mods) +
            "import soft_arm.domain\n"
            "print(json.dumps({'faulthandler': faulthandler.is_enabled(),\n"
            "                  'sigusr1': signal.getsignal(signal.SIGUSR1) == signal.SIG_DFL,\n"
            "                  'before': before}))\n" + REPORT)
    lines = _run_lines(code)
    first, out = json.loads(lines[-2]), json.loads(lines[-1])
    assert first["faulthandler"] is False and first["sigusr1"] is True, first
    assert out["env"] == [None, None, None] and out["blas"] == first["before"], (first, out)


def test_pinning_first_sets_the_variables_before_numpy_loads():
    out = _run("import sys\n"
               "from common.blas import pin_blas\n"
               "pin_blas()\n"
               "assert 'numpy' not in sys.modules\n"
               "import numpy\n" + REPORT)
    assert out["env"] == ["1", "1", "1"]
    assert out["blas"] and set(out["blas"]) == {1}, out


def test_numpy_first_is_limited_at_run_time():
    out = _run("import numpy\n"
               "from common.blas import pin_blas\n"
               "pin_blas()\n" + REPORT)
    assert out["blas"] and set(out["blas"]) == {1}, out


def test_a_node_process_is_pinned_when_it_starts():
    """run_node (every node's main) pins before it makes a node; the node modules import numpy
    first, so this is the run-time limit. The factory reports and refuses (exit status 2)."""
    code = ("import numpy\n"
            "from common.errors import SoftArmError\n"
            "from soft_arm.runtime import run_node\n"
            "def factory():\n"
            "    exec(%r, {})\n"
            "    raise SoftArmError('reported')\n"
            "run_node(factory, lambda run: 0, args=['pin-test'])\n" % REPORT)
    out = _run(code, status=2)
    assert out["env"] == ["1", "1", "1"]
    assert out["blas"] and set(out["blas"]) == {1}, out
