"""Importing the soft_arm package pins numpy's BLAS to one thread, whether numpy loads before it or after.

Each case runs in a fresh interpreter with the three thread variables removed from its environment.
No ROS graph: the package's ``__init__`` imports neither rclpy nor a node module.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG_SRC = ROOT / "ros2_ws" / "src" / "soft_arm"
VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run(code: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in VARS}
    env["PYTHONPATH"] = os.pathsep.join([str(PKG_SRC), str(ROOT)])
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


REPORT = ("import json, os, sys\n"
          "from threadpoolctl import threadpool_info\n"
          "print(json.dumps({'env': [os.environ.get(v) for v in %r],\n"
          "                  'blas': [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']}))\n"
          % (VARS,))


def test_soft_arm_first_sets_the_variables_before_numpy_loads():
    out = _run("import sys\n"
               "import soft_arm\n"
               "assert 'numpy' not in sys.modules\n"
               "import numpy\n" + REPORT)
    assert out["env"] == ["1", "1", "1"]
    assert out["blas"] and set(out["blas"]) == {1}, out


def test_numpy_first_is_limited_at_run_time():
    out = _run("import numpy\n"
               "import soft_arm\n" + REPORT)
    assert out["blas"] and set(out["blas"]) == {1}, out
