"""A command run outside the project's environment says so in one line (standard library only).

``python -m synthesis`` started by a Python that lacks the project's dependencies would die in
an import traceback; :func:`missing_module_message` turns that into one line naming the module
and the set-up step.
"""

from __future__ import annotations

import sys

__all__ = ["missing_module_message"]


def missing_module_message(error: ImportError, prog: str) -> str:
    """``error: <prog> needs module 'X', which <python> does not have: run 'make venv' ...``."""
    name = getattr(error, "name", None) or str(error)
    return (f"error: {prog} needs module {name!r}, which {sys.executable} does not have; set up the "
            f"project's environment with 'make venv' and run it as .venv/bin/python -m {prog.split()[-1]}")
