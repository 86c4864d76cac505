"""A command run outside the project's environment says so in one line (standard library only).

``python -m synthesis`` started by a Python that lacks the project's dependencies would die in
an import traceback; :func:`missing_module_message` turns that into one line naming the module
and the set-up step.
"""

from __future__ import annotations

import importlib.util
import sys

__all__ = ["absent_module", "missing_module_message"]


def absent_module(error: BaseException) -> str | None:
    """The top-level module whose absence ``error`` reports, or None if it reports something else.

    Only a ``ModuleNotFoundError`` whose module's top-level package this Python cannot find
    (``importlib.util.find_spec`` is None) means the environment lacks it. ``from numpy import
    no_such_name``, ``import numpy.no_such_sub`` or a broken extension module are bugs, not a
    missing set-up step.
    """
    if not isinstance(error, ModuleNotFoundError) or not error.name:
        return None
    top = error.name.split(".")[0]
    if top in sys.modules:
        return None
    try:
        return top if importlib.util.find_spec(top) is None else None
    except (ImportError, ValueError):
        return None


def missing_module_message(error: ImportError, prog: str) -> str:
    """``error: <prog> needs module 'X', which <python> does not have: run 'make venv' ...``."""
    name = getattr(error, "name", None) or str(error)
    return (f"error: {prog} needs module {name!r}, which {sys.executable} does not have; set up the "
            f"project's environment with 'make venv' and run it as .venv/bin/python -m {prog.split()[-1]}")
