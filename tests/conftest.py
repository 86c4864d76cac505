"""Test-session settings shared by every test module."""

import os

# Two cores: competing OpenBLAS threads made small eigenvalue problems 10-25x slower here.
# Child processes (nodes, CLIs) inherit these.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MPLBACKEND", "Agg")

# A shell that starts a job in the background (`make test &`) leaves SIGINT ignored, and an
# ignored disposition is inherited through exec: the tests that Ctrl-C a child process would
# then hang. A Python-level handler here is reset to the default in every child at exec.
import signal as _signal  # noqa: E402

if _signal.getsignal(_signal.SIGINT) is _signal.SIG_IGN:
    _signal.signal(_signal.SIGINT, _signal.default_int_handler)
