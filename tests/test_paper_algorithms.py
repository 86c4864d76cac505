"""The paper's initialisation IV-A and Algorithms 1-3 (synthesis.paper) at small N."""

import numpy as np
import pytest

from common.errors import ParameterError
from sim.params import ModelSpec
from synthesis import paper
from synthesis.controllability import controllability_p0
from synthesis.kstep import kstep
from synthesis.hinf import closed_loop_norm
from synthesis.plant import paper_plant
from synthesis.structure import check_gain, structure_mask

N = 6


@pytest.fixture(scope="module")
def plant():
    return paper_plant(ModelSpec(n=N))


@pytest.fixture(scope="module")
def init(plant):
    return paper.initialise(plant)


def test_initialisation_constrains_rows_last_to_first(plant, init):
    steps = [h.step for h in init.history]
    assert steps[0] == "init-K-unstructured"
    ks = [s for s in steps if s.startswith("init-K-row-")]
    assert ks == [f"init-K-row-{r}" for r in range(N, 0, -1)]
    assert steps.count("init-P") == N + 1
    check_gain(init.K, N)
    assert init.options["p0_lmi11_max_eig"] < 0
    # every entry certifies: norm <= LMI bound, and >= sigma_max(D11) = 1
    for h in init.history:
        assert 1.0 <= h.gamma_certified <= h.gamma_lmi * (1 + 1e-7)


@pytest.mark.parametrize("method", ["alg1", "alg2", "alg3"])
def test_method_keeps_structure_and_certifies(plant, init, method):
    r = paper.design(plant, method, init=init)
    K = check_gain(r.K, N)
    assert not K[~structure_mask(N)].any()
    assert r.gamma_certified == pytest.approx(closed_loop_norm(plant, K), rel=1e-12)
    # sigma_max(D11) = 1 bounds every closed-loop norm of the paper's plant from below
    assert r.gamma_certified >= 1.0
    assert r.gamma_certified <= r.gamma_lmi * (1 + 1e-7)
    assert r.method == method and r.iterations >= 1
    assert r.options["riccati_delta"] == paper.DEFAULTS["riccati_delta"]
    assert len(r.options["max_abs_k_history"]) == len(r.history)


@pytest.mark.parametrize("method", ["alg1", "alg2", "alg3"])
def test_from_a_bounded_start_gamma_falls_and_gains_grow(plant, method):
    """From K0 = -[I I] (certified 2.249 at N = 6) each algorithm lowers gamma by growing the gains."""
    K0 = -np.hstack([np.eye(N), np.eye(N)])
    g0 = closed_loop_norm(plant, K0)
    r = paper.design(plant, method, start_K=K0, max_iter=6)
    check_gain(r.K, N)
    assert r.gamma_certified < g0 - 0.05
    assert np.abs(r.K).max() > 1.0


def test_alg2_not_worse_than_its_start(plant):
    K0 = -np.hstack([np.eye(N), np.eye(N)])
    r = paper.design(plant, "alg2", start_K=K0, max_iter=8, alpha=0.5)
    start = r.history[0]
    assert start.step == "start-P"
    # the LMI bound of the iterates (P_k, K_k) cannot increase (convexity of (10) in K and in P),
    # and the certified norm of the result is below the starting bound
    lmi_seq = [h.gamma_lmi for h in r.history if h.step == "P"]
    assert all(b <= a * (1 + 1e-6) for a, b in zip([start.gamma_lmi] + lmi_seq, lmi_seq))
    assert r.gamma_certified <= start.gamma_lmi
    assert r.gamma_certified <= start.gamma_certified


def test_alg3_trust_region_bounds_every_step(plant):
    K0 = -np.hstack([np.eye(N), np.eye(N)])
    eps1 = 0.05
    r = paper.design(plant, "alg3", start_K=K0, max_iter=3, eps1=eps1, eps=1e-9)
    assert r.iterations == 3
    ks = r.options["max_abs_k_history"]
    # |K_k| grows by at most eps1 per K-step (entrywise max norm)
    assert np.abs(r.K - K0).max() <= 3 * eps1 + 1e-6
    assert max(ks) <= 1.0 + 3 * eps1 + 1e-6


def test_sdp_pstep_option_runs_and_agrees(plant):
    K0 = -np.hstack([np.eye(N), np.eye(N)])
    # CLARABEL by name: the SDP P-step is compared with the bounded-real P-step, so the solver is
    # one known interior-point method, not whichever the chain reaches (synthesis.sdp.solve_sdp).
    r = paper.design(plant, "alg1", start_K=K0, max_iter=1, pstep="sdp", solver="CLARABEL")
    check_gain(r.K, N)
    assert r.options["pstep"] == "sdp"
    # the SDP P-step's optimum is the closed-loop norm (bounded-real lemma)
    p = [h for h in r.history if h.step == "P"][0]
    assert p.gamma_lmi == pytest.approx(p.gamma_certified, rel=2e-4)


def test_stopping_rule_and_cap(plant):
    K0 = -np.hstack([np.eye(N), np.eye(N)])
    r = paper.design(plant, "alg1", start_K=K0, max_iter=2, eps=1e-12)
    assert r.iterations == 2 and not r.converged and "max_iter" in r.message
    r = paper.design(plant, "alg1", start_K=K0, max_iter=50, eps=10.0)
    assert r.iterations == 1 and r.converged


@pytest.mark.parametrize("bad", [{"alpha": 1.5}, {"eps": 0}, {"nonsense": 1}, {"pstep": "x"},
                                 {"p0_scale": 2.0}, {"solver": "FOO"}, {"max_iter": 0}])
def test_bad_options_raise(plant, bad):
    with pytest.raises(ParameterError):
        paper.design(plant, "alg2", start_K=-np.hstack([np.eye(N), np.eye(N)]), **bad)


def test_unknown_method(plant):
    with pytest.raises(ParameterError, match="method"):
        paper.design(plant, "alg4")


def test_init_roundtrip(tmp_path, init):
    p = tmp_path / "init.npz"
    init.save(p)
    back = paper.InitResult.load(p)
    assert np.array_equal(back.K, init.K) and np.array_equal(back.P, init.P)
    assert [h.to_dict() for h in back.history] == [h.to_dict() for h in init.history]


def test_p0_scale_barely_changes_the_unstructured_kstep(plant):
    """(11) is kept by P -> tP (t <= 1); the unstructured K-step's K hardly depends on t."""
    P0, _ = controllability_p0(plant)
    full = np.ones((N, 2 * N), dtype=bool)
    Ka, ga, _ = kstep(plant, P0, full)
    Kb, gb, _ = kstep(plant, 0.01 * P0, full)
    assert gb > 10 * ga                     # the LMI bound scales like 1/t
    assert np.abs(Ka - Kb).max() <= 1e-3 * np.abs(Ka).max()


def test_progress_lines_and_seed_option(plant):
    lines = []
    K0 = -np.hstack([np.eye(N), np.eye(N)])
    r = paper.design(plant, "alg1", start_K=K0, max_iter=1, progress=lines.append, seed=3)
    assert all(isinstance(s, str) for s in lines) and len(lines) == len(r.history)
    assert "certified" in lines[-1] and r.options["seed"] == 3
