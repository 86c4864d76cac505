#!/usr/bin/env python
"""What a run of the tests ran on: the processor, the BLAS kernels, the installed versions.

Numerical results move with the processor and the OpenBLAS kernel it selects (other kernels,
other rounding), so a CI log starts with this (``make info``; ``.ci/run`` calls it first):

* the processor: vendor, family, model, model name, logical CPUs, and ``OPENBLAS_CORETYPE`` /
  ``OPENBLAS_L2_SIZE`` when set (they override the kernel OpenBLAS would pick);
* every BLAS/LAPACK library loaded by numpy, scipy.linalg and cvxopt (which ships its own
  OpenBLAS): its owner, version and kernel (threadpoolctl's ``architecture``), threads;
* the versions of the numerical stack, and whether the whole environment equals
  ``constraints.txt`` (``pip freeze --exclude-editable`` less the project's own packages).

Usage (from the repository root)::

    .venv/bin/python scripts/machine_info.py
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from common.blas import BLAS_THREAD_VARS

ROOT = Path(__file__).resolve().parents[1]
CONSTRAINTS = ROOT / "constraints.txt"
#: the distributions whose versions decide the numbers (printed one per line)
STACK = ("numpy", "scipy", "cvxpy", "clarabel", "cvxopt", "scs", "slycot", "control", "threadpoolctl",
         "pytest", "hypothesis")
#: the project's own packages (installed from this tree, not locked)
OWN = ("softarm", "soft_arm")


def processor() -> dict:
    """Vendor, family, model and model name of the first CPU in /proc/cpuinfo (Linux)."""
    keys = {"vendor_id": "vendor", "cpu family": "family", "model": "model", "model name": "model name"}
    out = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break                                   # the first processor only
                k, _, v = line.partition(":")
                if k.strip() in keys:
                    out[keys[k.strip()]] = v.strip()
    except OSError:
        out["model name"] = platform.processor() or platform.machine()
    return out


def blas_libraries() -> list:
    """threadpoolctl's record of every BLAS library that numpy, scipy.linalg and cvxopt load."""
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    try:
        import cvxopt  # noqa: F401
        import cvxopt.lapack  # noqa: F401
    except ImportError:
        pass
    from threadpoolctl import threadpool_info
    return [lib for lib in threadpool_info() if lib.get("user_api") == "blas"]


def _owner(path: str) -> str:
    for part in Path(path).parts[::-1]:
        if part.endswith(".libs"):
            return part[:-5]
    return Path(path).name


def frozen() -> list:
    """``pip freeze --exclude-editable`` lines, less the project's own packages."""
    r = subprocess.run([sys.executable, "-m", "pip", "freeze", "--exclude-editable", "--disable-pip-version-check"],
                       capture_output=True, text=True, check=True)
    own = {o.replace("_", "-") for o in OWN}
    return [ln for ln in r.stdout.splitlines()
            if ln.strip() and ln.split("==")[0].split(" @ ")[0].strip().lower().replace("_", "-") not in own]


def locked() -> list:
    return [ln.strip() for ln in CONSTRAINTS.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def main() -> int:
    cpu = processor()
    print(f"processor: {cpu.get('vendor', '?')} family {cpu.get('family', '?')} model {cpu.get('model', '?')} "
          f"({cpu.get('model name', '?')}), {os.cpu_count()} logical CPUs, {platform.machine()}")
    for var in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", *BLAS_THREAD_VARS):
        if os.environ.get(var):
            print(f"  {var}={os.environ[var]}")
    print(f"python: {platform.python_version()} ({sys.executable})")
    for lib in blas_libraries():
        print(f"blas: {_owner(lib['filepath'])}: {lib.get('internal_api')} {lib.get('version')}, "
              f"kernel {lib.get('architecture')}, {lib.get('num_threads')} threads ({Path(lib['filepath']).name})")
    for name in STACK:
        try:
            print(f"  {name}=={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            print(f"  {name}: not installed")
    if CONSTRAINTS.exists():
        have, want = set(frozen()), set(locked())
        if have == want:
            print(f"installed: {len(have)} distributions, equal to constraints.txt")
        else:
            print(f"installed: differs from constraints.txt: not locked {sorted(have - want)}, "
                  f"locked but not installed {sorted(want - have)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
