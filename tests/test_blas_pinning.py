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

ROOT = Path(__file__).resolve().parents[1]
PKG_SRC = ROOT / "ros2_ws" / "src" / "soft_arm"
VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run(code: str, status: int = 0) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in VARS}
    env["PYTHONPATH"] = os.pathsep.join([str(PKG_SRC), str(ROOT)])
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == status, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


REPORT = ("import json, os, sys\n"
          "from threadpoolctl import threadpool_info\n"
          "print(json.dumps({'env': [os.environ.get(v) for v in %r],\n"
          "                  'blas': [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']}),"
          " flush=True)\n"
          % (VARS,))


def test_importing_soft_arm_leaves_blas_alone():
    out = _run("import soft_arm, soft_arm.domain, soft_arm.dds\n" + REPORT)
    assert out["env"] == [None, None, None], out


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
