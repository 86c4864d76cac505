"""The shared infrastructure package ``common``: its old homes in ``sim`` re-export it, and it
depends on nothing else of the project."""

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["errors", "atomic", "outputs"])
def test_sim_modules_reexport_the_same_objects(name):
    new = importlib.import_module(f"common.{name}")
    old = importlib.import_module(f"sim.{name}")
    assert old.__all__ == new.__all__ and new.__all__
    for attr in new.__all__:
        assert getattr(old, attr) is getattr(new, attr), f"sim.{name}.{attr}"


def test_an_error_raised_through_one_name_is_caught_through_the_other():
    import common.errors
    import sim.errors
    with pytest.raises(sim.errors.ParameterError):
        raise common.errors.ParameterError("E", -1.0, "must be finite and > 0")
    with pytest.raises(common.errors.SoftArmError):
        raise sim.errors.PlanError("plan.yaml: n", "must be an integer")


def test_common_imports_no_other_package_of_the_project():
    code = ("import sys\n"
            "import common, common.errors, common.atomic, common.outputs, common.envcheck, common.cli\n"
            "bad = sorted({m.split('.')[0] for m in sys.modules} & {'sim', 'arm', 'synthesis', 'spawner', "
            "'ros2lite', 'soft_arm', 'rclpy', 'numpy', 'yaml'})\n"
            "print(bad)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
