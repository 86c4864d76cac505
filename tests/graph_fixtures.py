"""The graph tests' helpers: :mod:`spawner.harness` (shared with the benchmarks), under the name
the test modules import."""

from spawner.harness import *  # noqa: F401,F403
from spawner.harness import PKG_SRC, PY, ROOT, SPAWN, __all__  # noqa: F401
