"""One BLAS thread per process: the one home of the variables and of the pinning.

Two cores, up to 41 node processes: competing OpenBLAS threads made small eigenvalue problems
10-25x slower here (BENCHMARKS.md). A process that starts nodes or tests gives its children
:func:`one_thread_env`; a node process calls :func:`pin_blas` when it starts
(``soft_arm.runtime.run_node``). Standard library only (``threadpoolctl`` is imported
only when numpy is already loaded).
"""

from __future__ import annotations

import os
import sys

__all__ = ["BLAS_THREAD_VARS", "one_thread_env", "pin_blas"]

#: The variables OpenBLAS, OpenMP and MKL read when they load.
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_thread_env() -> dict:
    """The environment entries that limit every BLAS of a new process to one thread."""
    return {v: "1" for v in BLAS_THREAD_VARS}


def pin_blas() -> None:
    """Limit this process's BLAS to one thread (and its children's, through the environment).

    Before numpy loads, the variables are what counts; once numpy has loaded its BLAS, the
    environment no longer reaches it and the limit is applied at run time with
    ``threadpoolctl.threadpool_limits(1)``.
    """
    os.environ.update(one_thread_env())
    if "numpy" in sys.modules:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
