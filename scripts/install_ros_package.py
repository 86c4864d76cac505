"""Install the ROS package (``ros2_ws/src/soft_arm``) into this Python's environment, from a copy.

    .venv/bin/python scripts/install_ros_package.py [--target DIR]

setuptools builds in the directory pip hands it: ``build/lib``, ``build/bdist.*`` and
``soft_arm.egg-info`` would be left beside the sources, and a stale ``build/lib`` shadows
nothing at run time but is easily mistaken for the package. The package is copied into a temp
directory first (without any such leftovers or caches) and installed from there, so the checkout
stays as it is. ``make venv`` calls this; ``--target DIR`` installs into a directory instead (the
test of this script).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "ros2_ws" / "src" / "soft_arm"
#: What a build leaves in a package directory (never copied).
LEFTOVERS = ("build", "*.egg-info", "__pycache__")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="install_ros_package.py", description=__doc__.splitlines()[0])
    ap.add_argument("--target", type=Path, help="install into this directory (pip --target) instead")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="soft_arm-install-") as tmp:
        copy = Path(tmp) / PKG.name
        shutil.copytree(PKG, copy, ignore=shutil.ignore_patterns(*LEFTOVERS))
        cmd = [sys.executable, "-m", "pip", "install", "-q", "--disable-pip-version-check", "--no-build-isolation",
               "--no-deps"]
        cmd += ["--target", str(args.target)] if args.target else ["--force-reinstall"]
        return subprocess.run(cmd + [str(copy)]).returncode


if __name__ == "__main__":
    sys.exit(main())
