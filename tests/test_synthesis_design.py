"""Design methods: structure kept, certified >= lower bound, gradients, radii."""

import math

import numpy as np
import pytest

from common.errors import SolverError, StructureError
from sim.params import ModelSpec
from sim.beam import state_space
from sim.simulate import zoh
from synthesis import structure as st
from synthesis.design import criterion, design
from synthesis.evaluation import evaluate
from synthesis.hinf import closed_loop_norm
from synthesis.lower_bound import lmi_lower_bound, lower_bound
from synthesis.nonsmooth import GainMap, HinfObjective, diagonal_start
from synthesis.plant import Weights, paper_plant, weighted_plant
from synthesis.sampled import (SettlingObjective, sampled_problem, spectral_radius_delay, spectral_radius_one_dead,
                               spectral_radius_zoh)

N = 6


def test_structure_parametrisation_and_validator():
    n = 7
    assert st.structure_mask(n).sum() == st.n_free(n) == 6 * n - 4
    rng = np.random.default_rng(0)
    th = rng.standard_normal(st.n_free(n))
    K = st.unpack(th, n)
    np.testing.assert_array_equal(st.pack(K), th)
    bad = K.copy()
    bad[0, 3] = 1e-3
    with pytest.raises(StructureError, match=r"K\[1,4\]"):
        st.check_gain(bad)
    bad = K.copy()
    bad[2, 2] = np.nan
    with pytest.raises(StructureError, match="not finite"):
        st.check_gain(bad)
    with pytest.raises(StructureError, match="expected N=8"):
        st.check_gain(K, 8)


def _fd_check(obj, theta, rng, rel=1e-3):
    f, g = obj.value_grad(theta)
    d = rng.standard_normal(theta.size)
    e = 1e-6
    fd = (obj.value_grad(theta + e * d)[0] - obj.value_grad(theta - e * d)[0]) / (2 * e)
    assert fd == pytest.approx(g @ d, rel=rel, abs=1e-9)


def test_gradients_match_finite_differences():
    rng = np.random.default_rng(3)
    spec = ModelSpec(n=N)
    gm = GainMap(N)
    th = diagonal_start(N, gm, 2.0, 2.0) + 0.2 * rng.standard_normal(gm.p)
    _fd_check(HinfObjective.from_plant(paper_plant(spec), gm, method="bbbs", tol=1e-12), th, rng)
    _fd_check(sampled_problem(weighted_plant(spec), 0.01, method="bbbs", tol=1e-12), th, rng)
    _fd_check(sampled_problem(weighted_plant(spec), 0.01, delay=True, method="bbbs", tol=1e-12), th, rng)
    _fd_check(SettlingObjective(spec, 0.01, gm), th, rng, rel=1e-5)


@pytest.mark.parametrize("method", ["nonsmooth", "sampled", "settle"])
def test_methods_keep_structure_and_bounds(method):
    spec = ModelSpec(n=N)
    res, obj = design(spec, method, k_max=5.0, n_random=0, maxiter=40)
    K = st.check_gain(res.K, N)                          # in S
    assert np.abs(K).max() <= 5.0 + 1e-12
    m = evaluate(spec, K, obj)
    # every gamma printed is recomputed from K, by both norm methods
    assert m["gamma_certified"] == pytest.approx(m["gamma_certified_slycot"], rel=1e-6)
    assert m["gamma_paper_plant"] == pytest.approx(m["gamma_paper_plant_slycot"], rel=1e-6)
    assert m["gamma_paper_plant"] >= 1.0                  # sigma_max(D11) = 1
    lb = lower_bound(obj.plant(spec), dt=obj.dt)
    assert m["gamma_certified"] >= lb.gamma * (1 - 1e-6)


def test_diagonal_pattern_stays_diagonal():
    spec = ModelSpec(n=N)
    res, _ = design(spec, "settle", pattern="diagonal", n_random=0, maxiter=30)
    st.check_gain(res.K, N, mask=st.diagonal_mask(N))


def test_nonsmooth_improves_on_its_start():
    spec = ModelSpec(n=N)
    P = paper_plant(spec)
    res, _ = design(spec, "nonsmooth", k_max=10.0, n_random=0, maxiter=60)
    start = closed_loop_norm(P, np.hstack([-np.eye(N), -np.eye(N)]))
    assert res.gamma_certified < start
    assert res.gamma_certified == pytest.approx(closed_loop_norm(P, res.K), rel=1e-9)


def test_lower_bounds_two_ways():
    """Riccati bisection and the convex LMI agree on a weighted plant; the paper plant's bound is 1."""
    spec = ModelSpec(n=N)
    W = weighted_plant(spec, Weights(1.0, 0.5, 0.2))
    ric = lower_bound(W)
    lmi = lmi_lower_bound(W)
    assert ric.gamma == pytest.approx(lmi.gamma, rel=1e-3)
    # the central gain achieves the bound (to the bisection tolerance)
    assert ric.gamma <= ric.gamma_achieved <= ric.gamma * (1 + 2e-4)
    assert lower_bound(paper_plant(spec)).gamma == pytest.approx(1.0, abs=1e-15)
    # The SDP's infimum is not attained (K unbounded): on some BLAS kernels Clarabel stops there
    # with InsufficientProgress; the chain (synthesis.sdp.choose_solver) answers with another solver.
    lb_paper = lmi_lower_bound(paper_plant(spec))
    assert lb_paper.gamma == pytest.approx(1.0, abs=1e-4)
    assert lb_paper.info["status"] in ("optimal", "optimal_inaccurate")
    # the diagonal sequence -k[I, I] approaches the bound 1 from above
    P = paper_plant(spec)
    g = [closed_loop_norm(P, -k * np.hstack([np.eye(N), np.eye(N)])) for k in (10, 100, 1000)]
    assert g[0] > g[1] > g[2] > 1.0 and g[2] - 1.0 < 2e-3


def test_lmi_lower_bound_goes_down_its_solver_chain_and_names_every_failure(monkeypatch):
    from synthesis import sdp
    W = weighted_plant(ModelSpec(n=4), Weights(1.0, 0.5, 0.2))
    real = sdp._solve_one
    failing = set()

    def solve_one(prob, solver, what, *args):
        if solver in failing:
            raise SolverError(f"{what}: {solver} failed with status 'made to fail'")
        return real(prob, solver, what, *args)
    monkeypatch.setattr(sdp, "_solve_one", solve_one)
    failing.add("CVXOPT")
    lb = lmi_lower_bound(W)
    assert lb.info["solver"] == "CLARABEL"
    assert lb.info["solvers_failed"] == ["LMI lower bound: CVXOPT failed with status 'made to fail'"]
    assert lb.gamma == pytest.approx(lower_bound(W).gamma, rel=1e-3)
    failing.update({"CLARABEL", "SCS"})
    with pytest.raises(SolverError, match="every solver failed") as e:
        lmi_lower_bound(W)
    assert all(f"{s} failed with status 'made to fail'" in str(e.value) for s in ("CVXOPT", "CLARABEL", "SCS"))
    with pytest.raises(SolverError, match="CLARABEL failed with status 'made to fail'"):
        lmi_lower_bound(W, solver="CLARABEL")          # a named solver alone: its own error


def test_discrete_riccati_bound_below_every_structured_design():
    spec = ModelSpec(n=N)
    plant = weighted_plant(spec)
    lb = lower_bound(plant, dt=0.01)
    ob = sampled_problem(plant, 0.01, mask=st.full_mask(N), method="bbbs", tol=1e-10)
    assert ob.certify(ob.gmap.theta(lb.K)) == pytest.approx(lb.gamma_achieved, rel=1e-6)
    for k in (1.0, 5.0, 20.0):
        K = np.hstack([-k * np.eye(N), -k * np.eye(N)])
        assert ob.certify(ob.gmap.theta(K)) >= lb.gamma


def test_spectral_radii():
    """A fact to orient by: K = -[0.01 I, 0.01 I] is unstable sampled at 100 Hz for N = 60."""
    spec60 = ModelSpec(n=60)
    K = -0.01 * np.hstack([np.eye(60), np.eye(60)])
    r = spectral_radius_zoh(spec60, K, 0.01)
    assert 1.0 < r < 1.0001
    spec = ModelSpec(n=N)
    Kd = np.hstack([-2 * np.eye(N), -2 * np.eye(N)])
    # a diagonal K has no neighbour terms: the delay changes nothing
    assert spectral_radius_delay(spec, Kd, 0.01) == pytest.approx(spectral_radius_zoh(spec, Kd, 0.01), rel=1e-12)
    # K = 0: the undamped beam's modes stay on the unit circle
    assert spectral_radius_zoh(spec, np.zeros((N, 2 * N)), 0.01) == pytest.approx(1.0, abs=1e-9)
    # one dead segment: rho equals the loop with that row and column removed by hand
    Kt = st.unpack(np.random.default_rng(1).uniform(-3, 0, st.n_free(N)), N)
    worst, which = spectral_radius_one_dead(spec, Kt, 0.01)
    Ki = Kt.copy()
    Ki[which - 1, :] = 0
    Ki[:, which - 1] = 0
    Ki[:, N + which - 1] = 0
    assert worst == pytest.approx(spectral_radius_zoh(spec, Ki, 0.01), rel=1e-12)


def test_delay_loop_matches_simulation():
    """rho of the delay loop equals the growth rate of x_k+1 = Ad x_k + Bd (K_self x_k + K_nb x_k-1)."""
    spec = ModelSpec(n=N)
    A, B, _, _ = state_space(spec)
    Ad, Bd = zoh(A, B, 0.05)
    K = st.unpack(np.random.default_rng(2).uniform(-4, 1, st.n_free(N)), N)
    from synthesis.sampled import split_self_neighbours
    Ks, Kn = split_self_neighbours(K)
    x_prev = x = np.ones(2 * N)
    norms = []
    for k in range(3000):
        x, x_prev = Ad @ x + Bd @ (Ks @ x + Kn @ x_prev), x
        norms.append(np.linalg.norm(np.concatenate([x, x_prev])))
    rate = (norms[-1] / norms[-1001]) ** (1 / 1000)
    assert rate == pytest.approx(spectral_radius_delay((Ad, Bd), K, 0.05), rel=2e-3)


def test_settle_beats_best_diagonal_of_same_method():
    """At small N the default method's tridiagonal K settles faster than its diagonal K."""
    spec = ModelSpec(n=8)
    sc = criterion(spec)
    tri, _ = design(spec, "settle", n_random=0, maxiter=150)
    dia, _ = design(spec, "settle", pattern="diagonal", n_random=0, maxiter=150)
    s_tri, s_dia = sc(tri.K)[0], sc(dia.K)[0]
    assert math.isfinite(s_tri) and s_tri < s_dia


def test_weighted_plant_and_weights_syntax():
    spec = ModelSpec(n=N)
    w = Weights.parse("x=2,v=0.5,u=0.1")
    assert (w.wx, w.wv, w.wu, w.feedthrough) == (2.0, 0.5, 0.1, False)
    assert Weights.parse(w.spec_string()) == w
    P = weighted_plant(spec, w)
    K = st.unpack(np.random.default_rng(4).uniform(-2, 0, st.n_free(N)), N)
    A, B1, C, D = P.closed_loop(K)
    # z = [2 w; 0.5 w_dot; 0.1 u], no feedthrough
    x = np.random.default_rng(5).standard_normal(2 * N)
    np.testing.assert_allclose(C @ x, np.concatenate([2 * x[:N], 0.5 * x[N:], 0.1 * (K @ x)]), rtol=1e-14)
    assert not D.any()
    Pd = weighted_plant(spec, Weights.parse("x=1,v=1,u=1,D"))
    # with the feedthrough, gamma >= sigma_max(D11) = wv
    assert np.linalg.norm(Pd.D11, 2) == pytest.approx(1.0)
    assert closed_loop_norm(Pd, K) >= 1.0
    for bad in ("x=1,q=2", "x=a", "x=-1", "x=0,v=0"):
        with pytest.raises(ValueError):
            Weights.parse(bad)


def test_the_python_api_gathers_each_public_name_from_its_home():
    """``synthesis.api`` defines nothing: every name of its ``__all__`` is the object of the module
    whose job it is (docs/ARCHITECTURE.md, one home per concept)."""
    import importlib
    import synthesis.api as api
    homes = {"defaults": ("METHODS", "PATTERNS", "DEFAULT_METHOD", "DEFAULT_K_MAX", "DEFAULT_WEIGHTS",
                          "DEFAULT_RATE_HZ"),
             "objective": ("Objective", "objective_for"), "design": ("design",), "evaluation": ("evaluate",),
             "run": ("run", "find_stable_alternative"), "check": ("check",)}
    seen = []
    for mod, names in homes.items():
        home = importlib.import_module(f"synthesis.{mod}")
        for name in names:
            assert getattr(api, name) is getattr(home, name), name
            assert name in home.__all__, (mod, name)
            seen.append(name)
    assert sorted(seen) == sorted(api.__all__)
