"""Solving an SDP with cvxpy: the solver chain, the memory estimate and budget, the status checks.

Every cvxpy entry point of the synthesis (the P- and K-steps, LMI (11), the LMI lower bound) solves
through :func:`solve_sdp` with the chain of :func:`choose_solver`: the solver status is checked
every time, :class:`common.errors.InfeasibleError` / :class:`common.errors.SolverError`
otherwise, and a diagnostics dict is returned. :func:`estimate_memory` gives the bytes a solver
will need for an LMI of a given size; every solve refuses with
:class:`common.errors.MemoryBudgetError` stating the estimate when it does not fit
:func:`memory_budget`.

cvxpy is imported inside the functions that solve: importing it takes about a second, and the
modules that build LMIs are imported by designs that never call a solver.
"""

from __future__ import annotations

import os
import time

from common.errors import InfeasibleError, MemoryBudgetError, ParameterError, SolverError

__all__ = ["SOLVERS", "memory_budget", "estimate_memory", "choose_solver", "solve_sdp"]

#: Solver names the LMI steps accept (cvxpy spelling; "lowrank" is the K-step's structured solver,
#: :mod:`synthesis.lowrank`); "auto" picks a chain by size (:func:`choose_solver`).
SOLVERS = ("auto", "lowrank", "CLARABEL", "CVXOPT", "SCS", "SDPA", "MOSEK")
#: Clarabel forms a dense (s x s) block, s = n(n+1)/2, per n x n PSD cone; measured: the
#: 240 x 240 cone (s = 28920) took about 16 GB, i.e. about 2.4 x 8 s^2 bytes.
_CLARABEL_FACTOR = 2.4
#: "auto" tries Clarabel (after CVXOPT) only below this estimate.
_AUTO_CLARABEL_BYTES = 1.5e9


def memory_budget() -> float:
    """Bytes a solver call may use: ``SOFTARM_MEMORY_BUDGET`` (bytes) or 60 % of MemAvailable."""
    env = os.environ.get("SOFTARM_MEMORY_BUDGET")
    if env:
        return float(env)
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return 0.6 * float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return 4e9


def estimate_memory(solver: str, n_lmi: int, n_vars: int, n_lin: int = 0) -> float:
    """Estimated peak bytes of one interior-point (or SCS) solve of an LMI problem.

    Parameters
    ----------
    solver : str
        Solver name (cvxpy spelling).
    n_lmi : int
        Order of the (largest) LMI block.
    n_vars : int
        Number of scalar decision variables.
    n_lin : int
        Number of scalar linear inequalities.

    Returns
    -------
    float
        Bytes. Models: Clarabel ``2.4 * 8 * s^2`` with ``s = n(n+1)/2`` (its dense
        cone block, calibrated on the 16 GB observed at n = 240); CVXOPT and
        MOSEK/SDPA the scaled constraint matrix (``n^2`` rows by m variables, twice)
        plus the ``m x m`` Schur complement; SCS the sparse data and iterates.
    """
    s = n_lmi * (n_lmi + 1) / 2.0
    m = n_vars
    if solver == "CLARABEL":
        return _CLARABEL_FACTOR * 8.0 * s * s + 8.0 * 4 * (s + m + n_lin) ** 1.0 * 50
    if solver == "SCS":
        return 8.0 * (20 * s + 4 * m * n_lmi + 10 * (m + n_lin)) + 5e7
    # CVXOPT, MOSEK, SDPA: dense scaled G (n^2 x m) twice, Schur complement m x m, workspace
    return 8.0 * (2.0 * n_lmi * n_lmi * m + 2.0 * m * m + 20.0 * n_lmi * n_lmi + 4 * n_lin * m) + 5e7


def choose_solver(solver: str, n_lmi: int, n_vars: int, n_lin: int = 0) -> list:
    """Solvers to try, in order. ``"auto"``: CVXOPT (interior point suited to few variables
    and one large LMI), then Clarabel where its memory estimate is below 1.5 GB, then SCS.
    A named solver is tried alone."""
    if solver not in SOLVERS:
        raise ParameterError("solver", solver, f"must be one of {', '.join(SOLVERS)}")
    if solver != "auto":
        return [solver]
    out = ["CVXOPT"]
    if estimate_memory("CLARABEL", n_lmi, n_vars, n_lin) < _AUTO_CLARABEL_BYTES:
        out.append("CLARABEL")
    out.append("SCS")
    return out


def _check_installed(solver: str):
    import cvxpy as cp  # cvxpy: heavy (~1 s); loaded by the first SDP only
    if solver not in cp.installed_solvers():
        raise ParameterError("solver", solver, f"not installed (installed: {', '.join(cp.installed_solvers())})")


def solve_sdp(prob, solvers, what: str, n_lmi: int, n_vars: int, n_lin: int = 0,
           budget: float | None = None, solver_options: dict | None = None) -> dict:
    """Solve with the first solver of ``solvers`` that succeeds (memory check before each).

    A solver that fails (an error, a status other than optimal / optimal_inaccurate, a memory
    estimate over the budget) hands over to the next; the answer's ``solvers_failed`` lists
    their messages. InfeasibleError is raised at once (another solver would not make the LMI
    feasible). If every solver fails: a lone solver's own error, else a SolverError (a
    MemoryBudgetError if every one was over the budget) naming each solver and its status.
    """
    errors, kinds = [], []
    budget = memory_budget() if budget is None else float(budget)
    for solver in solvers:
        try:
            info = _solve_one(prob, solver, what, n_lmi, n_vars, n_lin, budget,
                              solver_options if len(solvers) == 1 else None)
            info["solvers_failed"] = errors
            return info
        except InfeasibleError:
            raise
        except (SolverError, MemoryBudgetError) as e:
            if len(solvers) == 1:
                raise
            errors.append(str(e))
            kinds.append(type(e))
    if not errors:
        raise SolverError(f"{what}: no solver to try")
    cls = MemoryBudgetError if all(k is MemoryBudgetError for k in kinds) else SolverError
    raise cls(f"{what}: every solver failed ({'; '.join(errors)})")


def _raw_status(raw) -> str | None:
    """The solver's own status word in cvxpy's raw result (Clarabel's ``status``, CVXOPT's
    ``"status"``, SCS's ``info["status"]``), or None."""
    st = getattr(raw, "status", None)
    if st is None and isinstance(raw, dict):
        st = raw.get("status")
        if st is None and isinstance(raw.get("info"), dict):
            st = raw["info"].get("status")
    return None if st is None else str(st)


def _cvxpy_solve(prob, solver: str, what: str, opts: dict) -> None:
    """``prob.solve(solver=solver, **opts)`` in its three public steps, so that a solver error
    names the solver's own status (cvxpy maps every failing one to 'solver_error')."""
    import cvxpy as cp  # cvxpy: heavy (~1 s); loaded by the first SDP only
    data, chain, inverse = prob.get_problem_data(solver, solver_opts=opts)
    try:
        raw = chain.solve_via_data(prob, data, False, False, opts)
    except cp.error.SolverError as e:
        raise SolverError(f"{what}: {solver} failed: {e}") from None
    try:
        prob.unpack_results(raw, chain, inverse)
    except cp.error.SolverError:
        own = _raw_status(raw)
        note = "" if own == cp.SOLVER_ERROR else f" (cvxpy: {cp.SOLVER_ERROR!r})"
        raise SolverError(f"{what}: {solver} failed with status {own!r}{note}") from None


def _solve_one(prob, solver: str, what: str, n_lmi: int, n_vars: int, n_lin: int,
               budget: float, solver_options: dict | None) -> dict:
    import cvxpy as cp  # cvxpy: heavy (~1 s); loaded by the first SDP only
    _check_installed(solver)
    est = estimate_memory(solver, n_lmi, n_vars, n_lin)
    if est > budget:
        raise MemoryBudgetError(
            f"{what}: {solver} on a {n_lmi} x {n_lmi} LMI with {n_vars} variables needs about "
            f"{est / 1e9:.1f} GB, budget {budget / 1e9:.1f} GB (choose another solver or a smaller N)")
    opts = dict(solver_options or {})
    if solver == "CVXOPT":
        opts.setdefault("kktsolver", "chol")
        opts.setdefault("max_iters", 200)
    if solver == "SCS":
        # bounded: SCS is the last fallback, and its point is re-certified exactly anyway
        opts.setdefault("max_iters", 20000)
        opts.setdefault("eps", 1e-7)
    t0 = time.perf_counter()
    _cvxpy_solve(prob, solver, what, opts)
    dt = time.perf_counter() - t0
    status = prob.status
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(f"{what}: {solver} reports the LMI infeasible ({status})")
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise SolverError(f"{what}: {solver} returned status {status!r}")
    # "optimal_inaccurate" is accepted only because every caller recomputes the LMI bound
    # of the returned point exactly (lmi_gamma) and rejects it if it is infinite.
    return {"solver": solver, "status": status, "solve_time_s": dt, "n_lmi": n_lmi,
            "n_vars": n_vars, "memory_estimate_bytes": est,
            "solver_iterations": getattr(prob.solver_stats, "num_iters", None)}

