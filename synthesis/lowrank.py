"""The K-step SDP by CVXOPT's cone solver with a Schur complement built from low rank (solver "lowrank").

Each free gain entry moves the K-step's LMI by a rank-2 matrix; :func:`lowrank_sdp` builds the
interior-point method's Schur complement from that structure instead of from dense constraint
matrices (``docs/PAPER_ALGORITHMS.md``). The K-step (:func:`synthesis.kstep.kstep`) tries it first.

cvxopt is imported inside the functions that call it: only a K-step with constrained rows needs it.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg

from common.errors import InfeasibleError, SolverError
from synthesis.bmi import sym

__all__ = ["lowrank_sdp"]


def lowrank_sdp(A0, B0, Ub, Vb, rows, cols, margin, G_lin=None, h_lin=None, max_iters=200):
    """The K-step SDP by CVXOPT's cone solver with a Schur complement built from low rank.

    Solves ``min gamma`` s.t. ``A0 - gamma B0 + sum_i theta_i G_i <= -margin I`` (and
    ``G_lin [theta; gamma] <= h_lin``), where ``G_i = u_i v_i' + v_i u_i'`` with
    ``u_i = Ub[:, rows_i]``, ``v_i = Vb[:, cols_i]``: each free gain entry moves the LMI by a
    rank-2 matrix. A generic solver forms ``tr(W G_i W G_j)`` from dense ``G_i`` (the cost that
    dominates the cvxpy path, ~n_theta n_lmi^3 per iteration); here, with the scaling's
    ``S = rti rti'``, ``tr(G_i S G_j S) = 2 ((v_i'S u_j)(v_j'S u_i) + (v_i'S v_j)(u_i'S u_j))``
    comes from three small products, ``O(n_lmi^3 + n_theta^2)`` per iteration.

    Returns
    -------
    theta : ndarray, shape (n_theta,)
    gamma : float
    info : dict
    """
    import cvxopt       # imported here: only a K-step with constrained rows needs it
    from cvxopt import solvers  # cvxopt: loaded by the low-rank K-step only

    # Constants
    n_lmi = A0.shape[0]
    n_theta = rows.size
    n_x = n_theta + 1
    n_lin = 0 if G_lin is None else G_lin.shape[0]
    Gl = np.zeros((n_lin, n_x)) if G_lin is None else np.asarray(G_lin, float)
    hl = np.zeros(n_lin) if h_lin is None else np.asarray(h_lin, float)
    Gg = -sym(B0)                                    # the LMI's gamma direction
    h_s = -(sym(A0) + margin * np.eye(n_lmi))           # s = h - G x >= 0  <=>  LMI <= -margin I
    dims = {"l": n_lin, "q": [], "s": [n_lmi]}
    h = cvxopt.matrix(np.concatenate([hl, h_s.ravel(order="F")]))
    c = cvxopt.matrix(np.concatenate([np.zeros(n_theta), [1.0]]))    # Objective: min gamma
    G = _constraint_operator(Ub, Vb, rows, cols, Gg, Gl)
    kktsolver = _kkt_solver(Ub, Vb, rows, cols, Gg, Gl, G)

    # Constraints: G x + s = h, s in the cones; solved, status checked
    t0 = time.perf_counter()
    opts = {"show_progress": False, "maxiters": int(max_iters)}
    try:
        sol = solvers.conelp(c, G, h, dims, kktsolver=kktsolver, options=opts)
    except (ValueError, ArithmeticError) as e:
        raise SolverError(f"K-step SDP: lowrank failed: {e}") from None
    status = sol["status"]
    if status == "primal infeasible":
        raise InfeasibleError("K-step SDP: lowrank reports the LMI infeasible (primal infeasible)")
    if sol["x"] is None or status not in ("optimal", "unknown"):
        raise SolverError(f"K-step SDP: lowrank returned status {status!r}")
    x = np.asarray(sol["x"]).ravel()
    # "unknown" (stalled near the optimum) is accepted for the same reason as in synthesis.sdp:
    # the caller recomputes the LMI bound of the returned K exactly and rejects an infinite one.
    info = {"solver": "lowrank", "status": "optimal" if status == "optimal" else "optimal_inaccurate",
            "solve_time_s": time.perf_counter() - t0, "solver_iterations": sol.get("iterations"),
            "gap": sol.get("gap"), "relative_gap": sol.get("relative gap"), "memory_estimate_bytes": None}
    return x[:n_theta], float(x[n_theta]), info


def _constraint_operator(Ub, Vb, rows, cols, Gg, Gl):
    """CVXOPT's ``G(x, y, alpha, beta, trans)``: ``x = [theta; gamma]`` to ``[Gl x; vec(LMI(x))]`` and back.

    Ub : (n_lmi, p), Vb : (n_lmi, q), rows, cols : (n_theta,) ints, Gg : (n_lmi, n_lmi), Gl : (n_lin, n_theta + 1).
    The LMI part is column-major ``vec`` of ``sum_i theta_i G_i + gamma Gg``, its adjoint reads the lower triangle.
    """
    import cvxopt  # cvxopt: loaded by the low-rank K-step only
    n_theta, n_lin, n_lmi = rows.size, Gl.shape[0], Gg.shape[0]

    def lmi_of(x):
        Kt = np.zeros((Ub.shape[1], Vb.shape[1]))
        Kt[rows, cols] = x[:n_theta]
        Z = Ub @ Kt @ Vb.T
        return Z + Z.T + x[n_theta] * Gg

    def lmi_adjoint(Z):
        Zs = np.tril(Z) + np.tril(Z, -1).T            # CVXOPT reads the lower triangle
        T = Ub.T @ Zs @ Vb
        return np.concatenate([2.0 * T[rows, cols], [np.sum(Gg * Zs)]])

    def G(x, y, alpha=1.0, beta=0.0, trans="N"):
        if trans == "N":
            xv = np.asarray(x).ravel()
            out = np.concatenate([Gl @ xv, lmi_of(xv).ravel(order="F")])
        else:
            zv = np.asarray(x).ravel()
            out = Gl.T @ zv[:n_lin] + lmi_adjoint(zv[n_lin:].reshape(n_lmi, n_lmi, order="F"))
        yv = np.asarray(y).ravel()
        y[:] = cvxopt.matrix(alpha * out + beta * yv)
    return G


def _schur_complement(W, Ub, Vb, rows, cols, Gg, Gl):
    """``H = G' W^-1 W^-T G`` from the low-rank products, shape (n_theta + 1, n_theta + 1) (module text)."""
    n_theta, n_lin = rows.size, Gl.shape[0]
    n_x = n_theta + 1
    rti = np.asarray(W["rti"][0])
    S = rti @ rti.T
    SU, SV = S @ Ub, S @ Vb
    SUU, SVV, SVU = Ub.T @ SU, Vb.T @ SV, Vb.T @ SU
    H = np.empty((n_x, n_x))
    H[:n_theta, :n_theta] = 2.0 * (SVU[np.ix_(cols, rows)] * SVU[np.ix_(cols, rows)].T
                       + SVV[np.ix_(cols, cols)] * SUU[np.ix_(rows, rows)])
    Q = S @ Gg @ S
    hg = 2.0 * (Ub.T @ Q @ Vb)[rows, cols]
    H[:n_theta, n_theta] = hg
    H[n_theta, :n_theta] = hg
    H[n_theta, n_theta] = np.sum(Gg * Q)
    if n_lin:
        di = np.asarray(W["di"]).ravel()
        H += Gl.T @ ((di ** 2)[:, None] * Gl)
    return H


def _kkt_solver(Ub, Vb, rows, cols, Gg, Gl, G):
    """CVXOPT's ``kktsolver(W)``: factor the Schur complement once per iteration, return its solve ``f(x, y, z)``."""
    import cvxopt  # cvxopt: loaded by the low-rank K-step only
    from cvxopt import misc  # cvxopt: loaded by the low-rank K-step only
    n_x, n_lin, n_lmi = rows.size + 1, Gl.shape[0], Gg.shape[0]

    def kktsolver(W):
        H = _schur_complement(W, Ub, Vb, rows, cols, Gg, Gl)
        try:
            cf = scipy.linalg.cho_factor(sym(H))
            solve = lambda b: scipy.linalg.cho_solve(cf, b)  # noqa: E731
        except np.linalg.LinAlgError:
            lu = scipy.linalg.lu_factor(H)
            solve = lambda b: scipy.linalg.lu_solve(lu, b)  # noqa: E731

        def f(x, y, z):
            # ux = H^-1 (bx + G' W^-1 W^-T bz);  z := W uz = W^-T (G ux - bz)
            t = cvxopt.matrix(z)
            misc.scale(t, W, trans="T", inverse="I")
            misc.scale(t, W, inverse="I")
            gt = cvxopt.matrix(0.0, (n_x, 1))
            G(t, gt, trans="T")
            ux = solve(np.asarray(x).ravel() + np.asarray(gt).ravel())
            x[:] = cvxopt.matrix(ux)
            gz = cvxopt.matrix(0.0, (n_lin + n_lmi * n_lmi, 1))
            G(cvxopt.matrix(ux), gz)
            r = gz - z
            misc.scale(r, W, trans="T", inverse="I")
            z[:] = r
        return f
    return kktsolver
