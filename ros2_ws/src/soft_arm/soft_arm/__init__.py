"""ROS 2 adapters of the segmented soft arm: segment node, beam simulator, DDS profile, QoS.

The logic lives in the ROS-free packages ``arm`` (control law, lockstep, message validation),
``synthesis.gains`` (gain format) and ``sim`` (beam model); these nodes only move messages.

Importing the package pins numpy's BLAS to one thread (41 processes with default threading
thrash a 2-core machine). The package runs before any of its modules, so every node module gets
this with its first line of imports:

- ``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS`` are set to ``"1"``. When
  ``numpy`` is not yet in ``sys.modules`` (the node executables), this is what limits the BLAS:
  it reads them when numpy loads it. They also reach child processes.
- When numpy was imported first (a process that imported numpy before ``soft_arm``), the
  environment no longer reaches the already-initialised BLAS, so the limit is applied at run
  time with ``threadpoolctl.threadpool_limits(1)``.
"""

import os as _os
import sys as _sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ[_var] = "1"

if "numpy" in _sys.modules:
    from threadpoolctl import threadpool_limits as _threadpool_limits

    _threadpool_limits(1)
