"""LMI building blocks (synthesis.bmi, pstep, kstep, controllability, sdp): exact bounds, both P-steps,
the reduced K-step, memory refusal."""

import numpy as np
import pytest

from common.errors import InfeasibleError, MemoryBudgetError, ParameterError, SolverError
from sim.params import ModelSpec
from synthesis.bmi import bmi_matrix, gamma_min_affine, lmi_gamma
from synthesis.controllability import controllability_p0
from synthesis.kstep import kstep, row_masks
from synthesis.pstep import pstep_bounded_real, pstep_sdp
from synthesis.sdp import choose_solver, estimate_memory
from synthesis.hinf import closed_loop_norm
from synthesis.plant import paper_plant
from synthesis.structure import structure_mask


# The cvxpy path of these tests runs on CLARABEL by name, not down the solver chain
# (synthesis.sdp.solve_sdp): each test compares two formulations or two P-steps, so both sides
# must be solved by one known interior-point solver (CLARABEL, installed with cvxpy on every
# platform), not by whichever solver the chain reaches; the memory and iteration-limit tests are about
# CLARABEL's own estimate and status. A failure names the solver and its status (SolverError).
SDP_SOLVER = "CLARABEL"


def _plant(n, **kw):
    return paper_plant(ModelSpec(n=n, **kw))


def _diag_K(n, k):
    return -k * np.hstack([np.eye(n), np.eye(n)])


def test_lmi_gamma_is_where_the_certificate_flips():
    pl = _plant(6)
    K = _diag_K(6, 3.0)
    P, g, info = pstep_bounded_real(pl, K, delta=0.05)
    gl = lmi_gamma(pl, P, K)
    assert np.isfinite(gl)
    assert np.linalg.eigvalsh(bmi_matrix(pl, P, K, gl * (1 + 1e-6))).max() < 0
    assert np.linalg.eigvalsh(bmi_matrix(pl, P, K, gl * (1 - 1e-6))).max() > 0
    # the LMI is a certificate: the closed-loop norm cannot exceed it
    assert closed_loop_norm(pl, K) <= gl


def test_lmi_gamma_infinite_when_lyapunov_block_fails():
    pl = _plant(5)
    n = 10
    assert lmi_gamma(pl, np.eye(n), np.zeros((5, n))) == np.inf


def test_gamma_min_affine_analytic():
    # A0 - g B0 < 0 with A0 = diag(-1, 3), B0 = diag(0, 2): g > 1.5 (the null part -1 < 0)
    assert gamma_min_affine(np.diag([-1.0, 3.0]), np.diag([0.0, 2.0])) == pytest.approx(1.5)
    assert gamma_min_affine(np.diag([1.0, 3.0]), np.diag([0.0, 2.0])) == np.inf


@pytest.mark.parametrize("n", [6, 7, 8, 9, 10])
@pytest.mark.parametrize("k", [1.0, 10.0])
def test_pstep_riccati_equals_sdp(n, k):
    """The P-step both ways: bounded-real Riccati value vs the literal SDP optimum (Clarabel)."""
    pl = _plant(n)
    K = _diag_K(n, k)
    P, g, info = pstep_bounded_real(pl, K, delta=1e-4)
    assert g == pytest.approx(closed_loop_norm(pl, K), rel=1e-9)
    assert g <= info["gamma_lmi"] <= info["gamma_p"] * (1 + 1e-9)
    assert np.linalg.eigvalsh(P).min() > 0
    Ps, gs, si = pstep_sdp(pl, K, solver=SDP_SOLVER)
    assert si["status"] in ("optimal", "optimal_inaccurate")
    assert gs == pytest.approx(g, rel=2e-4)
    # the SDP's P certifies its own gamma exactly as well
    assert si["gamma_lmi"] == pytest.approx(g, rel=2e-4)
    assert si["gamma_lmi"] >= g * (1 - 1e-9)


def test_pstep_interior_margin_makes_room_for_the_kstep():
    pl = _plant(6)
    K = _diag_K(6, 1.0)
    P0, g0, _ = pstep_bounded_real(pl, K, delta=0.01, interior=0.0)
    K0, gk0, _ = kstep(pl, P0, structure_mask(6), solver="CVXOPT")
    P1, g1, i1 = pstep_bounded_real(pl, K, delta=0.01, interior=0.9)
    K1, gk1, _ = kstep(pl, P1, structure_mask(6), solver="CVXOPT")
    assert i1["eta"] > 0
    # eta = 0: the K-step cannot go below the P-step's gamma_p; with the margin it goes below the norm
    assert lmi_gamma(pl, P0, K0) >= 1.01 * g0 * (1 - 1e-5)
    assert closed_loop_norm(pl, K1) < g1 - 1e-3


def test_pstep_unstable_loop_is_infeasible():
    pl = _plant(5)
    with pytest.raises(InfeasibleError):
        pstep_bounded_real(pl, np.zeros((5, 10)))


def _literal_kstep(pl, P, mask, solver=SDP_SOLVER):
    """The K-step with every free entry of the mask a variable (no elimination)."""
    import cvxpy as cp
    n, m = pl.A.shape[0], pl.B2.shape[1]
    nw, nz = pl.B1.shape[1], pl.C1.shape[0]
    rows, cols = np.nonzero(mask)
    th = cp.Variable(rows.size)
    g = cp.Variable()
    import scipy.sparse as sp
    sel = sp.csr_matrix((np.ones(rows.size), (rows * n + cols, np.arange(rows.size))), shape=(m * n, rows.size))
    K = cp.reshape(sel @ th, (m, n), order="C")
    Acl = pl.A + pl.B2 @ K
    Ccl = pl.C1 + pl.D12 @ K
    T = P @ Acl
    M = cp.bmat([[T + T.T, P @ pl.B1, Ccl.T], [pl.B1.T @ P, -g * np.eye(nw), pl.D11.T],
                 [Ccl, pl.D11, -g * np.eye(nz)]])
    prob = cp.Problem(cp.Minimize(g), [0.5 * (M + M.T) << -1e-7 * np.eye(n + nw + nz)])
    prob.solve(solver=solver)
    assert prob.status == "optimal"
    return float(g.value)


@pytest.mark.parametrize("rows", [[5], [3, 4, 5], list(range(6))])
def test_kstep_elimination_matches_literal_sdp(rows):
    pl = _plant(6)
    P, _, _ = pstep_bounded_real(pl, _diag_K(6, 2.0), delta=0.05, interior=0.5)
    mask = row_masks(rows, 6)
    K, g, info = kstep(pl, P, mask, solver=SDP_SOLVER)
    assert info["free_rows"] == 6 - len(rows)
    assert not K[~mask].any()
    g_lit = _literal_kstep(pl, P, mask)
    assert g == pytest.approx(g_lit, rel=1e-4)
    # the recovered K attains the bound (exact recomputation)
    assert info["gamma_lmi"] == pytest.approx(g_lit, rel=1e-4)


def test_kstep_all_rows_free_is_an_eigenvalue_problem():
    pl = _plant(5)
    P, _, _ = pstep_bounded_real(pl, _diag_K(5, 2.0), delta=0.05, interior=0.5)
    K, g, info = kstep(pl, P, np.ones((5, 10), dtype=bool))
    assert info["solver"] == "eigen"
    assert g == pytest.approx(_literal_kstep(pl, P, np.ones((5, 10), dtype=bool)), rel=1e-4)
    assert info["gamma_lmi"] == pytest.approx(g, rel=1e-6)


def test_kstep_trust_region_is_entrywise():
    pl = _plant(5)
    K0 = _diag_K(5, 1.0)
    P, _, _ = pstep_bounded_real(pl, K0, delta=0.05, interior=0.9)
    K, g, info = kstep(pl, P, structure_mask(5), K_ref=K0, trust=0.01, solver="CVXOPT")
    assert np.abs(K - K0).max() <= 0.01 + 1e-6
    assert info["gamma_lmi"] <= lmi_gamma(pl, P, K0) + 1e-7


def test_kstep_infeasible_lyapunov_matrix():
    pl = _plant(5)
    # P = I: on ker(B2'P) = {v = 0}, x'(A'+A)x = 0, not < 0: no K works
    with pytest.raises(InfeasibleError):
        kstep(pl, np.eye(10), np.ones((5, 10), dtype=bool))


def test_memory_estimate_and_refusal():
    # calibrated on the measured 16 GB of Clarabel for the 240 x 240 LMI at N = 40
    est = estimate_memory("CLARABEL", 240, 237)
    assert 12e9 < est < 20e9
    assert estimate_memory("CVXOPT", 240, 237) < 1e9
    assert choose_solver("auto", 240, 237) == ["CVXOPT", "SCS"]
    pl = _plant(6)
    P, _, _ = pstep_bounded_real(pl, _diag_K(6, 1.0), delta=0.05, interior=0.5)
    with pytest.raises(MemoryBudgetError, match="GB"):
        kstep(pl, P, structure_mask(6), solver="CLARABEL", budget=1e3)
    with pytest.raises(ParameterError):
        kstep(pl, P, structure_mask(6), solver="NOPE")


def test_a_failing_solver_is_named_with_its_status():
    pl = _plant(6)
    P, _, _ = pstep_bounded_real(pl, _diag_K(6, 1.0), delta=0.05, interior=0.5)
    with pytest.raises(SolverError, match=r"K-step SDP: CVXOPT failed with status '\w+'"):
        kstep(pl, P, structure_mask(6), solver="CVXOPT", solver_options={"max_iters": 1})
    with pytest.raises(SolverError, match="K-step SDP: CLARABEL returned status 'user_limit'"):
        kstep(pl, P, structure_mask(6), solver="CLARABEL", solver_options={"max_iter": 1})


@pytest.mark.parametrize("kw", [{}, {"bc": "clamped"}, {"damping": 0.01}])
def test_controllability_p0_satisfies_lmi11(kw):
    pl = _plant(8, **kw)
    P0, info = controllability_p0(pl)
    assert np.linalg.eigvalsh(P0).min() > 0
    M = pl.A.T @ P0 + P0 @ pl.A - pl.B2 @ pl.B2.T
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).max() < 0
    # rho = 1/omega_1 for the undamped paper beam
    if not kw:
        S = -pl.A[8:, :8]
        assert info["rho"] == pytest.approx(1 / np.sqrt(np.linalg.eigvalsh(S).min()), rel=1e-8)


def test_controllability_p0_sdp():
    pl = _plant(5)
    P0, info = controllability_p0(pl, method="sdp", solver=SDP_SOLVER)
    assert info["lmi11_max_eig"] < 0 and info["p0_min_eig"] > 0
    assert np.trace(P0) == pytest.approx(10, rel=1e-6)


@pytest.mark.parametrize("case", ["tridiagonal", "rows_free", "trust"])
def test_lowrank_kstep_agrees_with_the_generic_solver(case):
    """The structured interior point (rank-2 Schur complement) and cvxpy + CVXOPT on the same
    K-step: same optimal gamma, each K certified exactly by lmi_gamma; the trust box is kept."""
    n = 7
    pl = _plant(n)
    K0 = _diag_K(n, 1.0)
    P, _, _ = pstep_bounded_real(pl, K0, delta=0.05, interior=0.9)
    kw = {}
    mask = structure_mask(n)
    if case == "rows_free":
        mask = row_masks([0, 3, 6], n)            # rows 2, 3, 5, 6 unconstrained (IV-A's shape)
    if case == "trust":
        kw = {"K_ref": K0, "trust": 0.02}
    Ka, ga, ia = kstep(pl, P, mask, solver="lowrank", **kw)
    Kb, gb, ib = kstep(pl, P, mask, solver="CVXOPT", **kw)
    assert ia["solver"] == "lowrank" and ib["solver"] == "CVXOPT"
    assert ia["gamma_lmi"] == pytest.approx(ib["gamma_lmi"], rel=1e-6)
    assert ga == pytest.approx(gb, rel=1e-6)
    for K in (Ka, Kb):
        assert np.all(K[~mask] == 0.0)
    if case == "trust":
        assert np.abs(Ka - K0)[mask].max() <= 0.02 + 1e-6


def test_auto_kstep_uses_the_structured_solver():
    pl = _plant(6)
    P, _, _ = pstep_bounded_real(pl, _diag_K(6, 1.0), delta=0.05, interior=0.9)
    _, _, info = kstep(pl, P, structure_mask(6))
    assert info["solver"] == "lowrank" and info["status"] == "optimal" and np.isfinite(info["gamma_lmi"])


def test_lmi_steps_validate_their_inputs_at_the_boundary():
    """A trust region without its center, or a mis-shaped P / K_ref, is one ParameterError naming it."""
    from common.errors import ParameterError
    from sim.params import ModelSpec
    from synthesis.plant import paper_plant
    from synthesis.structure import structure_mask
    n = 4
    plant = paper_plant(ModelSpec(n=n))
    K = -np.hstack([np.eye(n), np.eye(n)])
    P = np.eye(2 * n)
    mask = structure_mask(n)
    with pytest.raises(ParameterError, match="trust.*K_ref"):
        kstep(plant, P, mask, trust=1.0)
    with pytest.raises(ParameterError, match=r"K_ref=\(3, 8\): must have shape \(4, 8\)"):
        kstep(plant, P, mask, K_ref=np.zeros((3, 8)), trust=1.0)
    with pytest.raises(ParameterError, match=r"P=\(7, 7\)"):
        kstep(plant, np.eye(7), mask)
    with pytest.raises(ParameterError, match="trust=-1"):
        kstep(plant, P, mask, K_ref=K, trust=-1.0)
    with pytest.raises(ParameterError, match="trust.*P_ref"):
        pstep_sdp(plant, K, trust=1.0)
