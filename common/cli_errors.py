"""Generic command-line helpers: one-line usage errors and the error-to-exit-status mapping.

Every CLI of the project parses with :class:`ArgumentParser` and runs its body through
:func:`run_main`, so a bad value is one line on stderr with exit status 2 (the beam-model
arguments shared by several CLIs are in :mod:`sim.model_args`). Standard library only.
"""

from __future__ import annotations

import argparse
import sys

from common.envcheck import absent_module, missing_module_message
from common.errors import SoftArmError

__all__ = ["ArgumentParser", "run_main", "see_help", "usage_error"]


def see_help(prog: str) -> str:
    """The pointer every CLI of the project ends a usage error with: ``(see PROG --help)``."""
    return f"(see {prog} --help)"


def usage_error(prog: str, message: str) -> str:
    """The one wording of a command-line usage error (after ``error: ``): ``PROG: MESSAGE (see PROG --help)``."""
    return f"{prog}: {message} {see_help(prog)}"


class ArgumentParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose usage errors are one line on stderr, exit status 2:
    ``error: PROG: MESSAGE (see PROG --help)`` (:func:`usage_error`).

    (The stock parser prints the whole usage block first.) Sub-parsers made by
    ``add_subparsers`` inherit the class.
    """

    def error(self, message):
        self.exit(2, f"error: {usage_error(self.prog, message)}\n")


def run_main(fn, argv=None, *, interrupted: str = "interrupted") -> int:
    """Run ``fn(argv)``; a SoftArmError becomes one line on stderr and exit status 2.

    So does a ``ModuleNotFoundError`` for a module this Python does not have at all (the
    environment is not set up: :func:`common.envcheck.absent_module`). Any other import error is a
    crash: it propagates (traceback, exit status 1).

    Parameters
    ----------
    fn : callable
        ``fn(argv) -> int | None``, the command's body.
    argv : list of str, optional
    interrupted : str
        The line printed on Ctrl-C (exit status 130).
    """
    try:
        return int(fn(argv) or 0)
    except SoftArmError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        if absent_module(e) is None:
            raise       # a module of the project or a name in an installed one: a bug, with its traceback
        mod = fn.__module__
        if mod == "__main__":
            spec = getattr(sys.modules["__main__"], "__spec__", None)
            mod = spec.name if spec is not None else "softarm"
        print(missing_module_message(e, "python -m " + mod.split(".")[0]), file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"error: {e.filename}: no such file", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return 130
