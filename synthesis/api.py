"""The synthesis as a Python API: design, evaluate, run (design, refuse, write), re-check a gain directory.

``python -m synthesis`` is a thin shell over :func:`run` and :func:`check`. Each name is defined in
the module whose one job it is, and this module gathers the public ones in one import:

=============================  ==========================================================
:func:`design`                 one method's gain, and its objective (:mod:`synthesis.design`)
:func:`evaluate`               every figure of a gain, recomputed from K (:mod:`synthesis.evaluation`)
:func:`run`                    design, evaluate, refuse, write the gain directory (:mod:`synthesis.run`)
:func:`check`                  re-certify a gain directory (:mod:`synthesis.check`)
:class:`Objective`             what a method minimises (:mod:`synthesis.objective`)
``METHODS``, ``DEFAULT_...``   the choices and defaults (:mod:`synthesis.defaults`)
=============================  ==========================================================

The default design (``fault_tolerant``: the ``settle`` design with fallback rows) is described
in :mod:`synthesis.design` and ``docs/FAULT_TOLERANCE.md``.
"""

from synthesis.check import check
from synthesis.defaults import (DEFAULT_K_MAX, DEFAULT_METHOD, DEFAULT_RATE_HZ, DEFAULT_WEIGHTS, METHODS,
                                PATTERNS)
from synthesis.design import design
from synthesis.evaluation import evaluate
from synthesis.objective import Objective, objective_for
from synthesis.run import find_stable_alternative, run

__all__ = ["METHODS", "PATTERNS", "DEFAULT_METHOD", "DEFAULT_K_MAX", "DEFAULT_WEIGHTS", "DEFAULT_RATE_HZ",
           "Objective", "objective_for", "design", "evaluate", "run", "check", "find_stable_alternative"]
