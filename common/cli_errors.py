"""Generic command-line helpers: one-line usage errors, the error-to-exit-status mapping and a
stdout that survives its reader leaving.

Every CLI of the project parses with :class:`ArgumentParser` and runs its body through
:func:`run_main`, so a bad value is one line on stderr with exit status 2 (the beam-model
arguments shared by several CLIs are in :mod:`sim.model_args`). Standard library only.
"""

from __future__ import annotations

import argparse
import os
import sys

from common.envcheck import absent_module, missing_module_message
from common.errors import SoftArmError

__all__ = ["ArgumentParser", "PipeSafe", "pipe_safe_output", "run_main", "see_help", "usage_error"]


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


class PipeSafe:
    """A text stream that survives its reader going away (``COMMAND ... | head``).

    After a broken pipe the rest of the output is dropped, and the command goes on to write its
    files and to its normal exit status: what it computed is not lost because nobody reads the
    rest of its lines. The stream's descriptor is pointed at ``/dev/null`` so the interpreter's own
    flush at exit cannot fail either.
    """

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._drop()
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._drop()

    def _drop(self):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, self._stream.fileno())
        os.close(devnull)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def pipe_safe_output() -> None:
    """Make ``sys.stdout`` and ``sys.stderr`` :class:`PipeSafe` streams (once; a second call
    changes nothing): ``COMMAND 2>&1 | head`` puts both in the pipe that closes."""
    if not isinstance(sys.stdout, PipeSafe) and sys.stdout is not None:
        sys.stdout = PipeSafe(sys.stdout)
    if not isinstance(sys.stderr, PipeSafe) and sys.stderr is not None:
        sys.stderr = PipeSafe(sys.stderr)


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

    Notes
    -----
    stdout and stderr become :class:`PipeSafe` streams: ``fn`` runs to its end when their reader
    has gone.
    """
    pipe_safe_output()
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
