"""The project's exceptions and warnings: the one module they live in.

Each exception subclasses the builtin a caller would naturally catch
(``ValueError`` for bad input, ``RuntimeError`` for a failed computation), in
the manner of python-control's ``ControlArgument``/``ControlDimension``.
Command-line front ends map :class:`SoftArmError` to a one-line message and
exit status 2 (:func:`common.cli_errors.run_main`).
"""

__all__ = [
    "SoftArmError", "ParameterError", "ModelMismatchError", "StructureError",
    "GainFileError", "SolverError", "InfeasibleError", "MemoryBudgetError",
    "UnstableLoopError", "UnstableLoopWarning", "ModelWarning", "MessageError", "OutputExistsError", "PlanError",
    "UsageError",
]


class SoftArmError(Exception):
    """Base class of every error raised on purpose by this project."""


class ParameterError(SoftArmError, ValueError):
    """A parameter is out of its domain. ``field`` names it, ``value`` holds it."""

    def __init__(self, field, value, reason):
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field}={value!r}: {reason}")


class UsageError(SoftArmError, ValueError):
    """A command line argparse refuses; the message is argparse's own (``argument --n: invalid int value: 'x'``)."""


class ModelMismatchError(SoftArmError, ValueError):
    """Two parts disagree about the beam model (N, bc, damping or the hash)."""


class StructureError(SoftArmError, ValueError):
    """A gain matrix is outside the admissible set S (tridiagonal K1, K2) or mis-shaped."""


class GainFileError(SoftArmError, ValueError):
    """A gain file or gain directory is malformed. The message names the file and entry."""

    def __init__(self, path, entry, reason):
        self.path = str(path)
        self.entry = entry
        self.reason = reason
        where = f"{self.path}: {entry}" if entry else self.path
        super().__init__(f"{where}: {reason}")


class OutputExistsError(SoftArmError, FileExistsError):
    """An output target holds something this tool did not write (or a run it must not replace)."""


class SolverError(SoftArmError, RuntimeError):
    """A numerical solver failed or returned a status other than optimal."""


class InfeasibleError(SolverError):
    """An LMI or optimisation problem was reported infeasible."""


class MemoryBudgetError(SoftArmError, MemoryError):
    """A solver call was refused because its estimated memory does not fit."""


class UnstableLoopError(SoftArmError, RuntimeError):
    """A closed loop is unstable where stability is required (e.g. at the node rate)."""


class UnstableLoopWarning(UserWarning):
    """A closed loop is unstable; its H-infinity norm is reported as inf."""


class ModelWarning(UserWarning):
    """A model assumption is violated (e.g. L < 20 D for Euler-Bernoulli theory)."""


class MessageError(SoftArmError, ValueError):
    """A message on the graph is malformed; ``reason`` is a short category (``name``, ``length``,
    ``nonfinite``, ``stamp``) used to count drops, ``detail`` says what was wrong."""

    def __init__(self, reason, detail):
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


class PlanError(SoftArmError, ValueError):
    """A deployment plan (``spawner.plan``) is malformed or does not fit this machine.

    ``where`` names the plan file and the key (``hosts.a.segments``), ``reason`` says what is wrong.
    """

    def __init__(self, where, reason):
        self.where = str(where)
        self.reason = reason
        super().__init__(f"{self.where}: {reason}")
