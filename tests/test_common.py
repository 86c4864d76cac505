"""The shared infrastructure package ``common``: the one home of what it holds, depending on
nothing else of the project."""

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("old", ["sim.errors", "sim.atomic", "sim.outputs", "ros2lite.bag"])
def test_the_removed_compatibility_names_are_gone(old):
    """Removed in 0.2.0 (CHANGELOG.md): one home per concept, no second name for it."""
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)


def test_common_imports_no_other_package_of_the_project():
    code = ("import sys\n"
            "import common, common.errors, common.atomic, common.outputs, common.envcheck, common.cli_errors\n"
            "bad = sorted({m.split('.')[0] for m in sys.modules} & {'sim', 'arm', 'synthesis', 'spawner', "
            "'ros2lite', 'soft_arm', 'rclpy', 'numpy', 'yaml'})\n"
            "print(bad)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
