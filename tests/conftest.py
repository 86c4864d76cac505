"""Test-session settings shared by every test module."""

import os

# Two cores: competing OpenBLAS threads made small eigenvalue problems 10-25x slower here.
# Child processes (nodes, CLIs) inherit these.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MPLBACKEND", "Agg")
