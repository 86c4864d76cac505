"""The K-step's solution paths (eigen, low-rank, cvxpy) and its boundary checks.

The problem: the N = 4 paper plant, P0 of the energy method, the unstructured K-step with P0
(path "eigen"), the bounded-real P of that K (delta 1e-2, interior 0.9), then rows 3..4
constrained to S ("mixed") and every row in S ("S"), each with the low-rank solver and with
CVXOPT through cvxpy.

Where the pinned numbers come from and what they can hold to. They were computed by
``synthesis.kstep`` as it stood before it was split into one function per path (commit
2b06ad3, ``OPENBLAS_NUM_THREADS=1``). That the split changed nothing was checked on one machine
in one run (AMD EPYC family 23 model 49): the old and the new ``kstep`` with one P gave
bit-identical K and gamma on every path. Across processors (that machine and the one that wrote
the numbers) and OpenBLAS kernels (``OPENBLAS_CORETYPE=Haswell``, ``=SandyBridge``):

* P0 and the eigen path (closed form: a symmetric eigenvalue problem and a linear solve) move by
  at most 1.1e-13 relative: pinned to 1e-9.
* The bounded-real Riccati P (``scipy.linalg.solve_continuous_are`` at eta = 0.9 eta_max, close
  to where the equation stops being solvable) moves by up to 1.7e-8 relative for bit-identical
  inputs. This is the stage that moves; with one P (bit-identical) the K-step's K moves by
  2.4e-11 across kernels, and its two solvers agree to 1.6e-11.
* The K-step is sensitive to P (the optimum moves along a flat direction of gamma): K moved
  616 times P's relative motion (up to 7e-6 of max |K|), the optimal gamma 1e-2 times it (5e-11).

So a constrained K is checked by what defines it: zero outside the mask; the exact LMI bound of
(P, K) recomputed here (``lmi_gamma``), with (10) holding at that bound + 1e-9 and failing at
- 1e-9; the solver's gamma just above it (by the margin); both solvers agreeing with each other
within the run (same P) to 1e-8 of max |K|; the pinned gamma to the solver's accuracy (CVXOPT's
stopping rule, relative gap 1e-6). The pinned K is kept to 1e-4 of max |K|: 616 times the P motion
is 1e-5.
"""

import numpy as np
import pytest

from common.errors import ParameterError, SolverError
from sim.params import ModelSpec
from synthesis import lowrank
from synthesis.bmi import DEFAULT_MARGIN, bmi_matrix, lmi_gamma
from synthesis.controllability import controllability_p0
from synthesis.kstep import kstep, row_masks
from synthesis.pstep import pstep_bounded_real
from synthesis.plant import paper_plant
from synthesis.structure import structure_mask

N = 4
#: closed form (eigen path): moves <= 1.1e-13 across processors and kernels
EIGEN_RTOL = 1e-9
#: an SDP's optimal gamma, to the solver's accuracy (CVXOPT stops at a relative gap of 1e-6)
GAMMA_RTOL = 1e-6
#: a constrained K behind the Riccati P: 616 x P's motion (<= 1.7e-8) is 1e-5 of max |K|
K_RTOL = 1e-4
#: the two solvers on one P (measured 1.6e-11 of max |K|)
AGREE_RTOL = 1e-8
#: name -> (gamma, K) from the K-step before the split (see the module docstring for the tolerances)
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
    P0, _ = controllability_p0(pl)
    K_free, _, _ = kstep(pl, P0, np.ones((N, 2 * N), dtype=bool))
    P, _, _ = pstep_bounded_real(pl, K_free, delta=1e-2, interior=0.9)
    return pl, P0, P


def _mask(pattern):
    return row_masks(range(2, N), N) if pattern == "mixed" else structure_mask(N)


def _rel(K, K_ref):
    K_ref = np.asarray(K_ref, float)
    return np.abs(K - K_ref).max() / np.abs(K_ref).max()


def _assert_reference(name, K, gamma):
    """The eigen path: closed form, pinned to EIGEN_RTOL."""
    g_ref, K_ref = REFERENCE[name]
    assert _rel(K, K_ref) <= EIGEN_RTOL, name
    assert gamma == pytest.approx(g_ref, rel=EIGEN_RTOL)


def _assert_defining_properties(pl, P, pattern, K, gamma, info):
    """A constrained K-step's answer is what its SDP defines (see the module docstring)."""
    mask = _mask(pattern)
    assert np.all(K[~mask] == 0.0)
    g_exact = lmi_gamma(pl, P, K)
    assert g_exact == info["gamma_lmi"]
    top = lambda g: np.linalg.eigvalsh(bmi_matrix(pl, P, K, g)).max()  # noqa: E731
    assert top(g_exact * (1 + 1e-9)) < 0.0 < top(g_exact * (1 - 1e-9))    # (10) holds just above it only
    assert top(gamma) < 0.0                                                 # and at the solver's gamma
    assert g_exact < gamma <= g_exact + 2 * DEFAULT_MARGIN * gamma      # by the margin, no more
    g_ref = REFERENCE[f"{pattern}_lowrank"][0]
    assert gamma == pytest.approx(g_ref, rel=GAMMA_RTOL)
    assert _rel(K, REFERENCE[f"{pattern}_{info['solver']}"][1]) <= K_RTOL


@pytest.fixture(scope="module")
def both_solvers(problem):
    """pattern -> solver -> K of that solver on the fixture's P (one run, one P)."""
    pl, _, P = problem
    return {pattern: {s: kstep(pl, P, _mask(pattern), solver=s)[0] for s in ("lowrank", "CVXOPT")}
            for pattern in ("mixed", "S")}


def test_every_row_free_is_the_eigen_path_and_gives_the_reference_gain(problem):
    pl, P0, _ = problem
    K, gamma, info = kstep(pl, P0, np.ones((N, 2 * N), dtype=bool))
    assert info["solver"] == "eigen" and info["n_vars"] == 1 and info["free_rows"] == N
    _assert_reference("eigen", K, gamma)


@pytest.mark.parametrize("solver", ["lowrank", "CVXOPT"])
@pytest.mark.parametrize("pattern", ["mixed", "S"])
def test_constrained_rows_give_the_gain_their_sdp_defines(problem, both_solvers, solver, pattern):
    pl, _, P = problem
    K, gamma, info = kstep(pl, P, _mask(pattern), solver=solver)
    assert info["solver"] == solver
    assert info["free_rows"] == (2 if pattern == "mixed" else 0)
    _assert_defining_properties(pl, P, pattern, K, gamma, info)
    other = both_solvers[pattern]["CVXOPT" if solver == "lowrank" else "lowrank"]
    assert _rel(K, other) <= AGREE_RTOL


def test_auto_takes_the_lowrank_path_first(problem, both_solvers):
    pl, _, P = problem
    K, gamma, info = kstep(pl, P, structure_mask(N))
    assert info["solver"] == "lowrank"
    _assert_defining_properties(pl, P, "S", K, gamma, info)
    assert _rel(K, both_solvers["S"]["lowrank"]) <= AGREE_RTOL


def test_auto_falls_back_to_the_cvxpy_chain_when_the_lowrank_solver_fails(problem, both_solvers, monkeypatch):
    pl, _, P = problem

    def fails(*args, **kwargs):
        raise SolverError("K-step SDP: lowrank failed: made to fail")
    monkeypatch.setattr(lowrank, "lowrank_sdp", fails)
    K, gamma, info = kstep(pl, P, structure_mask(N))
    assert info["solver"] == "CVXOPT"
    assert info["solvers_failed"][0] == "K-step SDP: lowrank failed: made to fail"
    _assert_defining_properties(pl, P, "S", K, gamma, info)
    assert _rel(K, both_solvers["S"]["CVXOPT"]) <= AGREE_RTOL
    with pytest.raises(SolverError, match="made to fail"):
        kstep(pl, P, structure_mask(N), solver="lowrank")


def test_auto_falls_back_when_the_lowrank_point_fails_the_exact_check(problem, both_solvers, monkeypatch):
    pl, _, P = problem
    real = lowrank.lowrank_sdp

    def far_off(*args, **kwargs):
        theta, gamma, info = real(*args, **kwargs)
        return -10.0 * theta, gamma, info          # positive feedback: (10) cannot hold
    monkeypatch.setattr(lowrank, "lowrank_sdp", far_off)
    K, gamma, info = kstep(pl, P, structure_mask(N))
    assert info["solver"] == "CVXOPT" and "(10) fails" in info["solvers_failed"][0]
    _assert_defining_properties(pl, P, "S", K, gamma, info)
    assert _rel(K, both_solvers["S"]["CVXOPT"]) <= AGREE_RTOL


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
        kstep(pl, args.pop("P"), args.pop("mask"), **args)
    assert e.value.field == name and text in str(e.value)
