"""The ROS package's install (``make venv``: ``scripts/install_ros_package.py``) builds from a copy.

setuptools would otherwise leave ``build/`` (``lib``, ``bdist.*``) and ``soft_arm.egg-info``
beside the sources. Only what the script does is asserted: whatever was in the package
directory before (a build someone ran by hand) is compared, not judged.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ros2_ws" / "src" / "soft_arm"

pytestmark = [pytest.mark.timeout(300)]


def _leftovers() -> set:
    return {p.name for p in PKG.iterdir() if p.name == "build" or p.name.endswith(".egg-info")}


def test_the_install_leaves_no_build_or_egg_info_in_the_tree(tmp_path):
    before = _leftovers()
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "install_ros_package.py"), "--target", str(site)],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (site / "soft_arm" / "segment_node.py").is_file()          # it did install the package
    assert (site / "soft_arm" / "__init__.py").read_bytes() == (PKG / "soft_arm" / "__init__.py").read_bytes()
    assert _leftovers() == before, sorted(_leftovers() - before)


def _recipe(*target) -> str:
    # not as a sub-make of `make test` (its "Entering directory" lines and flags stay out)
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS", "MAKEOVERRIDES")}
    r = subprocess.run(["make", "--no-print-directory", "-n", "-B", *target], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_make_venv_and_make_clean_leave_no_build_or_egg_info():
    """``make venv`` removes the egg-info the editable install leaves at the top of the tree, and
    ``make clean`` everything a build leaves (a dry run: what the recipes would do)."""
    venv = _recipe(".venv/.installed").splitlines()
    install = next(i for i, line in enumerate(venv) if "pip install" in line and " -e " in line)
    assert any(line.startswith("rm -rf softarm.egg-info") for line in venv[install + 1:]), venv
    words = _recipe("clean").split()
    assert words[:2] == ["rm", "-rf"], words
    for left in ("build", "softarm.egg-info", "ros2_ws/build", "ros2_ws/src/soft_arm/build",
                 "ros2_ws/src/soft_arm/*.egg-info"):
        assert left in words, (left, words)
