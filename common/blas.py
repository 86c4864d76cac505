"""One BLAS thread per process: the one home of the variables and of the pinning.

Two cores, up to 41 node processes: competing OpenBLAS threads made small eigenvalue problems
10-25x slower here (BENCHMARKS.md). A process that starts nodes or tests gives its children
:func:`one_thread_env`; a node process calls :func:`pin_blas` when it starts
(``soft_arm.runtime.run_node``); code that wants a limit for a while (the synthesis command,
a benchmark) uses :func:`blas_threads`. Standard library only (``threadpoolctl`` is imported
only when numpy is already loaded, or for :func:`blas_threads`).
"""

from __future__ import annotations

import contextlib
import os
import sys

__all__ = ["BLAS_THREAD_VARS", "one_thread_env", "threads_env", "pin_blas", "blas_threads"]

#: The variables OpenBLAS, OpenMP and MKL read when they load.
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def threads_env(threads: int) -> dict:
    """The environment entries that limit every BLAS of a new process to ``threads`` threads."""
    return {v: str(int(threads)) for v in BLAS_THREAD_VARS}


def one_thread_env() -> dict:
    """The environment entries that limit every BLAS of a new process to one thread."""
    return threads_env(1)


def pin_blas() -> None:
    """Limit this process's BLAS to one thread (and its children's, through the environment).

    Before numpy loads, the variables are what counts; once numpy has loaded its BLAS, the
    environment no longer reaches it and the limit is applied at run time with
    ``threadpoolctl.threadpool_limits(1)``.
    """
    os.environ.update(one_thread_env())
    if "numpy" in sys.modules:
        from threadpoolctl import threadpool_limits  # threadpoolctl: only once numpy has loaded its BLAS
        threadpool_limits(1)


@contextlib.contextmanager
def blas_threads(threads: int = 1):
    """Context manager: this process's BLAS limited to ``threads`` threads inside, as before after.

    For code that runs in a process it does not own (``synthesis.__main__.main`` called from Python,
    a benchmark's loop); a node process pins for its whole life with :func:`pin_blas`.
    """
    from threadpoolctl import threadpool_limits  # threadpoolctl: loaded by the callers that limit only
    with threadpool_limits(limits=threads):
        yield
