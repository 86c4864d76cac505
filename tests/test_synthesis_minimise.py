"""The multi-start search (synthesis.nonsmooth.minimise): both objectives through one interface,
the boundary checks, and the result pinned against the search before it was split into small
functions.

The reference values were computed by ``minimise`` as it stood before the split (commit
2b06ad3, ``OPENBLAS_NUM_THREADS=1``): N = 4, k_max 10, one random start besides the diagonal
one, 15 L-BFGS-B iterations per start; the H-infinity objective of the paper plant and the
settling cost of the 100 Hz ZOH loop. Across processors and OpenBLAS kernels (an AMD EPYC family 23
model 49 with its own, ``OPENBLAS_CORETYPE=Haswell`` and ``=SandyBridge``, against the machine that
wrote them) the search's theta moved by at most 2.4e-11 of max |theta| and its certified value by
1.1e-11 relative: the 15 L-BFGS-B iterations do not amplify rounding here, so 1e-9 holds with a
margin of 40.
"""

import numpy as np
import pytest

from common.errors import ParameterError
from sim.params import ModelSpec
from synthesis.nonsmooth import GainMap, HinfObjective, SearchObjective, minimise
from synthesis.plant import paper_plant
from synthesis.sampled import SettlingObjective

N = 4
HINF_GAMMA, HINF_ITERATIONS = 1.0616105245879284, 30
HINF_THETA = [
    -1.2042408178716328, -0.805703979509178, -6.7264908192335575, -0.8596453528405559,
    -0.6849397796972223, -1.7390927742308109, -1.1329794876907686, -1.0790463482756518,
    -6.583076667623387, -1.0838494221612378, -1.1578655529511899, -1.9095682823997857,
    -1.1127688497296693, -1.1024028260843812, -7.047865269393007, -1.7553616028923247,
    -1.555932904890811, -2.768955198606612, -1.2802980628249911, -7.397060046447079,
]
SETTLE_J, SETTLE_ITERATIONS = 901.7295619561651, 30
SETTLE_THETA = [
    -10.0, -6.335952315647352, -3.5297977713443767, -1.6058939690494318,
    -4.989291436797032, -5.125065085541935, 1.869929264050407, -0.6820610524807874,
    -2.9275999155120807, 0.5705552550856184, 1.597959136976835, -2.848909675853512,
    -2.4360447825870746, 2.0564579119244, -2.708013307292861, 0.9369225736545277,
    -6.743852382130722, -10.0, -4.43978847241508, -2.472194539666432,
]


def _hinf():
    return HinfObjective.from_plant(paper_plant(ModelSpec(n=N)), GainMap(N))


def _settle():
    return SettlingObjective(ModelSpec(n=N), 0.01, GainMap(N))


@pytest.mark.parametrize("make, gamma, iterations, theta, label", [
    (_hinf, HINF_GAMMA, HINF_ITERATIONS, HINF_THETA, "lbfgs"),
    (_settle, SETTLE_J, SETTLE_ITERATIONS, SETTLE_THETA, "settle-cost"),
])
def test_the_search_gives_the_reference_result(make, gamma, iterations, theta, label):
    obj = make()
    res = minimise(obj, 10.0, n_random=1, maxiter=15)
    got = obj.gmap.theta(res.K)
    assert np.abs(got - theta).max() <= 1e-9 * np.abs(theta).max()
    assert res.gamma_certified == pytest.approx(gamma, rel=1e-9)
    assert res.iterations == iterations == len(res.history)
    assert {h.step for h in res.history} == {f"{label}-start0", f"{label}-start1"}
    assert res.options["n_starts"] == 2 and res.options["selected_by"] == "lowest objective value"


@pytest.mark.parametrize("make", [_hinf, _settle])
def test_both_objectives_have_the_whole_search_interface(make):
    obj = make()
    members = set(SearchObjective.__annotations__) | {
        name for name in vars(SearchObjective) if not name.startswith("_")}
    missing = object()
    for name in members:
        assert getattr(obj, name, missing) is not missing, name
    obj.set_scale(np.zeros(obj.gmap.p))


def test_a_selection_criterion_picks_the_iterate():
    obj = _hinf()
    scores = []

    def select(K):
        scores.append(float(np.abs(K).max()))
        return scores[-1]
    res = minimise(obj, 10.0, n_random=0, maxiter=5, select=select)
    assert res.options["selected_by"].startswith("criterion")
    assert float(np.abs(res.K).max()) == min(scores)


@pytest.mark.parametrize("kwargs, name", [
    ({"n_random": -1}, "n_random"),
    ({"maxiter": 2.5}, "maxiter"),
    ({"max_seconds": 0.0}, "max_seconds"),
    ({"starts": [np.zeros(3)]}, "starts[0]"),
])
def test_bad_input_is_refused_with_its_name(kwargs, name):
    with pytest.raises(ParameterError) as e:
        minimise(_hinf(), 10.0, **kwargs)
    assert e.value.field == name


def test_bad_k_max_is_refused():
    with pytest.raises(ParameterError) as e:
        minimise(_hinf(), float("inf"))
    assert e.value.field == "k_max"
