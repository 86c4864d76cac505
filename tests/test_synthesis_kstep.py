"""The K-step's solution paths (eigen, low-rank, cvxpy) and its boundary checks.

The reference gains below were computed by ``synthesis.lmi.kstep`` as it stood before it was
split into one function per path (commit 2b06ad3, ``OPENBLAS_NUM_THREADS=1``), on the N = 4
paper plant: P0 of the energy method, the unstructured K-step with P0 (path "eigen"), the
bounded-real P of that K (delta 1e-2, interior 0.9), then rows 3..4 constrained to S ("mixed")
and every row in S ("S"), each with the low-rank solver and with CVXOPT through cvxpy.
"""

import numpy as np
import pytest

from common.errors import ParameterError, SolverError
from sim.params import ModelSpec
from synthesis import lmi
from synthesis.plant import paper_plant
from synthesis.structure import structure_mask

N = 4
#: name -> (gamma, K) from the K-step before the split (see the module docstring)
REFERENCE = {
    "eigen": (1006.3009467979529, [
        [-125.78768059671897, -0.0, -0.0, -0.0,
         -4886.099463041214, -0.0, -0.0, -0.0],
        [-0.0, -125.78768059671897, -0.0, -0.0,
         -0.0, -4886.099463041214, -0.0, -0.0],
        [-0.0, -0.0, -125.78768059671897, -0.0,
         -0.0, -0.0, -4886.099463041214, -0.0],
        [-0.0, -0.0, -0.0, -125.78768059671897,
         -0.0, -0.0, -0.0, -4886.099463041214],
    ]),
    "mixed_lowrank": (1.0034603943982787, [
        [-124.51692455806541, -0.8289299182105607, 0.05724882594558561, 0.03657450471948171,
         -4821.278303610211, -0.00016974597471556025, 1.1723121136952065e-05, 7.48966049367146e-06],
        [-0.8289299182818172, -124.45967572886092, -0.7923554107619278, 0.0938233376355917,
         -0.00016974597471556025, -4821.278291887094, -0.00016225632669413867, 1.9212778528042196e-05],
        [0.0, -0.7010002008953036, -124.68390771921781, -0.6097295874751899,
         0.0, 4.39685269287853, -4830.049039175937, 7.27938822117838],
        [0.0, 0.0, -0.44349343979446565, -125.38252070446093,
         0.0, 0.0, 7.180995585809603, -4829.621017382895],
    ]),
    "S_lowrank": (1.003460393295073, [
        [-124.44276579958488, -0.8783755288444467, 0.0, 0.0,
         -4818.652675218781, 4.1798420563858665, 0.0, 0.0],
        [-0.7650208696235844, -124.52726642437749, -0.7332539094320546, 0.0,
         3.2030210622503934, -4822.248333174069, 2.226373305967689, 0.0],
        [0.0, -0.6778722083498689, -124.47826037559692, -0.7127386194711076,
         0.0, 1.3250259639389779, -4824.128202469999, 0.5228269765616956],
        [0.0, 0.0, -0.4926988098422031, -125.4113586778007,
         0.0, 0.0, 3.8534713919139505, -4823.9167497863245],
    ]),
    "mixed_CVXOPT": (1.0034603943982785, [
        [-124.51692455806543, -0.828929918210561, 0.057248825945585634, 0.03657450471948171,
         -4821.278303610211, -0.00016974597471556025, 1.1723121136952067e-05, 7.489660493671461e-06],
        [-0.8289299182818174, -124.45967572886093, -0.792355410761928, 0.09382333763559171,
         -0.00016974597471556025, -4821.278291887094, -0.00016225632669413867, 1.92127785280422e-05],
        [0.0, -0.701000200977514, -124.6839077186594, -0.6097295786948467,
         0.0, 4.3968526190307085, -4830.049039254443, 7.279387982623705],
        [0.0, 0.0, -0.443493436423195, -125.38252071593358,
         0.0, 0.0, 7.180995919916785, -4829.621017347104],
    ]),
    "S_CVXOPT": (1.0034603932950732, [
        [-124.44276579913074, -0.8783755291916897, 0.0, 0.0,
         -4818.6526752021555, 4.179842051575619, 0.0, 0.0],
        [-0.7650208690799554, -124.52726642469219, -0.7332539094280127, 0.0,
         3.2030210766903426, -4822.24833317667, 2.226373302774858, 0.0],
        [0.0, -0.6778722066181737, -124.47826037792193, -0.7127386183424116,
         0.0, 1.3250259884287323, -4824.128202516213, 0.522826992967791],
        [0.0, 0.0, -0.49269880970887575, -125.41135867787776,
         0.0, 0.0, 3.85347139692201, -4823.916749792388],
    ]),
}


@pytest.fixture(scope="module")
def problem():
    pl = paper_plant(ModelSpec(n=N))
    P0, _ = lmi.controllability_p0(pl)
    K_free, _, _ = lmi.kstep(pl, P0, np.ones((N, 2 * N), dtype=bool))
    P, _, _ = lmi.pstep_bounded_real(pl, K_free, delta=1e-2, interior=0.9)
    return pl, P0, P


def _assert_reference(name, K, gamma):
    g_ref, K_ref = REFERENCE[name]
    K_ref = np.array(K_ref)
    assert np.abs(K - K_ref).max() <= 1e-9 * np.abs(K_ref).max(), name
    assert gamma == pytest.approx(g_ref, rel=1e-9)


def test_every_row_free_is_the_eigen_path_and_gives_the_reference_gain(problem):
    pl, P0, _ = problem
    K, gamma, info = lmi.kstep(pl, P0, np.ones((N, 2 * N), dtype=bool))
    assert info["solver"] == "eigen" and info["n_vars"] == 1 and info["free_rows"] == N
    _assert_reference("eigen", K, gamma)


@pytest.mark.parametrize("solver", ["lowrank", "CVXOPT"])
@pytest.mark.parametrize("pattern", ["mixed", "S"])
def test_constrained_rows_give_the_reference_gain(problem, solver, pattern):
    pl, _, P = problem
    mask = lmi.row_masks(range(2, N), N) if pattern == "mixed" else structure_mask(N)
    K, gamma, info = lmi.kstep(pl, P, mask, solver=solver)
    assert info["solver"] == solver
    assert info["free_rows"] == (2 if pattern == "mixed" else 0)
    assert np.all(K[~mask] == 0.0) and np.isfinite(info["gamma_lmi"])
    _assert_reference(f"{pattern}_{solver}", K, gamma)


def test_auto_takes_the_lowrank_path_first(problem):
    pl, _, P = problem
    K, gamma, info = lmi.kstep(pl, P, structure_mask(N))
    assert info["solver"] == "lowrank"
    _assert_reference("S_lowrank", K, gamma)


def test_auto_falls_back_to_the_cvxpy_chain_when_the_lowrank_solver_fails(problem, monkeypatch):
    pl, _, P = problem

    def fails(*args, **kwargs):
        raise SolverError("K-step SDP: lowrank failed: made to fail")
    monkeypatch.setattr(lmi, "_kstep_lowrank", fails)
    K, gamma, info = lmi.kstep(pl, P, structure_mask(N))
    assert info["solver"] == "CVXOPT"
    assert info["solvers_failed"][0] == "K-step SDP: lowrank failed: made to fail"
    _assert_reference("S_CVXOPT", K, gamma)
    with pytest.raises(SolverError, match="made to fail"):
        lmi.kstep(pl, P, structure_mask(N), solver="lowrank")


def test_auto_falls_back_when_the_lowrank_point_fails_the_exact_check(problem, monkeypatch):
    pl, _, P = problem
    real = lmi._kstep_lowrank

    def far_off(*args, **kwargs):
        theta, gamma, info = real(*args, **kwargs)
        return -10.0 * theta, gamma, info          # positive feedback: (10) cannot hold
    monkeypatch.setattr(lmi, "_kstep_lowrank", far_off)
    K, gamma, info = lmi.kstep(pl, P, structure_mask(N))
    assert info["solver"] == "CVXOPT" and "(10) fails" in info["solvers_failed"][0]
    _assert_reference("S_CVXOPT", K, gamma)


@pytest.mark.parametrize("kwargs, name, text", [
    ({"P": np.eye(3)}, "P", "(8, 8)"),
    ({"mask": np.ones((N, 3), dtype=bool)}, "mask", f"({N}, {2 * N})"),
    ({"solver": "NOPE"}, "solver", "must be one of"),
    ({"margin": -1.0}, "margin", ">= 0"),
    ({"margin": float("nan")}, "margin", ">= 0"),
    ({"trust": 0.5}, "trust", "needs K_ref"),
    ({"trust": 0.5, "K_ref": np.zeros((N, 3))}, "K_ref", f"({N}, {2 * N})"),
    ({"trust": 0.5, "K_ref": np.zeros((N, 2 * N)), "mask": np.ones((N, 2 * N), dtype=bool)}, "trust",
     "every row of K constrained"),
])
def test_bad_input_is_refused_at_the_boundary_with_its_name(problem, kwargs, name, text):
    pl, _, P = problem
    args = {"P": P, "mask": structure_mask(N)}
    args.update(kwargs)
    with pytest.raises(ParameterError) as e:
        lmi.kstep(pl, args.pop("P"), args.pop("mask"), **args)
    assert e.value.field == name and text in str(e.value)
