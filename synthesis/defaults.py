"""The synthesis' choices and defaults: methods, patterns, gain bound, weights, node rate, time budget.

One home for the values the Python API (:mod:`synthesis.api`), the command ``python -m synthesis``
and the spawner's test gains take as defaults (documented in ``docs/FORMATS.md``). Plain
constants: importing this module loads nothing else.
"""

__all__ = ["METHODS", "PATTERNS", "DEFAULT_METHOD", "DEFAULT_K_MAX", "DEFAULT_WEIGHTS", "DEFAULT_RATE_HZ",
           "DEFAULT_MAX_SECONDS"]

METHODS = ("settle", "fault_tolerant", "sampled", "nonsmooth", "alg1", "alg2", "alg3")
PATTERNS = ("tridiagonal", "diagonal")
#: The default design: the settle design (fastest tip settling) with fallback rows, every required
#: fault scenario at spectral radius <= 0.999 (docs/FAULT_TOLERANCE.md).
DEFAULT_METHOD = "fault_tolerant"
DEFAULT_K_MAX = 10.0
#: Default weights of the sampled H-infinity design and of the H-infinity figure reported
#: for the settle design (disturbance amplification of the ZOH loop, no feedthrough).
DEFAULT_WEIGHTS = "x=1,v=0.3,u=0.1"
DEFAULT_RATE_HZ = 100.0
#: Wall-time budget of the search (s) of the CLI. None: the search ends by its iteration
#: limits only, so the same command gives the same gains whatever the machine's load
#: (design times: BENCHMARKS.md, "Default design").
DEFAULT_MAX_SECONDS = None
