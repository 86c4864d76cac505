"""Infrastructure every package of the project shares; standard library only.

:mod:`common.errors` (the exceptions and warnings), :mod:`common.atomic` (temp path, then
rename), :mod:`common.outputs` (what a command may write over), :mod:`common.envcheck` (a command
run outside the project's environment), :mod:`common.cli_errors` (one-line usage errors, exit 2),
:mod:`common.blas` (one BLAS thread per process) and :mod:`common.pythonpath` (a child's
``PYTHONPATH``).
``common`` imports no other package of the project; every other package may import it.
"""
