"""H-infinity norm: two methods agreeing, analytic cases, certificates, instability."""

import math

import numpy as np
import pytest

from common.errors import UnstableLoopWarning
from sim.params import ModelSpec
from sim.simulate import zoh
from synthesis.hinf import hinf_norm, hinf_norm_with_peak, closed_loop_norm, sigma_max_curve
from synthesis.plant import paper_plant


def _random_stable(rng, n=12, m=3, p=4, dshift=0.1):
    A = rng.standard_normal((n, n))
    A -= (np.linalg.eigvals(A).real.max() + dshift) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), 0.3 * rng.standard_normal((p, m))


@pytest.mark.parametrize("seed", range(6))
def test_bbbs_and_slycot_agree_continuous(seed):
    A, B, C, D = _random_stable(np.random.default_rng(seed))
    a = hinf_norm(A, B, C, D, method="bbbs")
    b = hinf_norm(A, B, C, D, method="slycot")
    assert a == pytest.approx(b, rel=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_bbbs_and_slycot_agree_discrete(seed):
    A, B, C, D = _random_stable(np.random.default_rng(100 + seed))
    Ad, Bd = zoh(A, B, 0.05)
    a = hinf_norm(Ad, Bd, C, D, method="bbbs", dt=0.05)
    b = hinf_norm(Ad, Bd, C, D, method="slycot", dt=0.05)
    assert a == pytest.approx(b, rel=1e-6)


def test_analytic_second_order_peak():
    # G = wn^2 / (s^2 + 2 zeta wn s + wn^2): peak 1 / (2 zeta sqrt(1 - zeta^2)) at wn sqrt(1 - 2 zeta^2).
    wn, zeta = 3.0, 0.05
    A = np.array([[0.0, 1.0], [-wn ** 2, -2 * zeta * wn]])
    B = np.array([[0.0], [wn ** 2]])
    C = np.array([[1.0, 0.0]])
    D = np.zeros((1, 1))
    pk = hinf_norm_with_peak(A, B, C, D)
    assert pk.gamma == pytest.approx(1 / (2 * zeta * math.sqrt(1 - zeta ** 2)), rel=1e-8)
    assert pk.omega == pytest.approx(wn * math.sqrt(1 - 2 * zeta ** 2), rel=1e-4)
    assert pk.upper >= pk.gamma


def test_analytic_first_order_and_feedthrough():
    # 1/(s+2) + 0: peak 1/2 at 0; with D = 1: |1/(jw+2) + 1| peaks at w = 0 with 1.5.
    A, B, C = np.array([[-2.0]]), np.array([[1.0]]), np.array([[1.0]])
    assert hinf_norm(A, B, C, np.zeros((1, 1))) == pytest.approx(0.5, rel=1e-9)
    assert hinf_norm(A, B, C, np.ones((1, 1))) == pytest.approx(1.5, rel=1e-9)
    # with D = -1 the peak 1 is at infinite frequency
    pk = hinf_norm_with_peak(A, B, C, -np.ones((1, 1)))
    assert pk.gamma == pytest.approx(1.0, rel=1e-9) and math.isinf(pk.omega)


def test_certificate_flips_at_gamma():
    """sigma_max reaches gamma somewhere, and a fine grid never exceeds (1 + 2 tol) gamma."""
    A, B, C, D = _random_stable(np.random.default_rng(7), n=8, dshift=0.05)
    pk = hinf_norm_with_peak(A, B, C, D)
    w = np.concatenate([np.logspace(-3, 3, 4000), [pk.omega]])
    s = sigma_max_curve(A, B, C, D, w)
    assert s.max() <= pk.upper * (1 + 1e-12)
    assert s.max() >= pk.gamma * (1 - 1e-9)


def test_unstable_gives_inf_with_warning():
    A = np.array([[0.1, 0.0], [0.0, -1.0]])
    with pytest.warns(UnstableLoopWarning):
        assert math.isinf(hinf_norm(A, np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1))))
    with pytest.warns(UnstableLoopWarning):
        assert math.isinf(hinf_norm(np.array([[1.2]]), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), dt=0.1))


def test_paper_plant_orientation_facts():
    """The paper's plant: sigma_max(D11) = 1; K = -[100 I, 100 I] gives 1.010, -[10 I, 10 I] gives 1.100 at N = 40."""
    n = 40
    P = paper_plant(ModelSpec(n=n))
    assert np.linalg.norm(P.D11, 2) == pytest.approx(1.0, abs=1e-14)
    I = np.eye(n)  # noqa: E741
    g100 = closed_loop_norm(P, -100 * np.hstack([I, I]))
    g10 = closed_loop_norm(P, -10 * np.hstack([I, I]))
    assert round(g100, 3) == 1.010
    assert round(g10, 3) == 1.100
    assert g10 == pytest.approx(closed_loop_norm(P, -10 * np.hstack([I, I]), method="slycot"), rel=1e-6)


def test_dropping_zero_columns_changes_nothing():
    """The 3N all-zero disturbance columns of (8) change neither the closed loop nor its norm."""
    spec = ModelSpec(n=8)
    P, Pfull = paper_plant(spec), paper_plant(spec, drop_zero_columns=False)
    assert Pfull.B1.shape == (16, 32) and P.B1.shape == (16, 8)
    assert not Pfull.B1[:, 8:].any() and not Pfull.D11[:, 8:].any()
    K = np.hstack([-3 * np.eye(8), -2 * np.eye(8)])
    assert closed_loop_norm(P, K) == pytest.approx(closed_loop_norm(Pfull, K), rel=1e-9)
    # the BMI (10) only sees B1 B1' and D11 D11' (and B1 D11'), which are equal:
    np.testing.assert_array_equal(P.B1 @ P.B1.T, Pfull.B1 @ Pfull.B1.T)
    np.testing.assert_array_equal(P.D11 @ P.D11.T, Pfull.D11 @ Pfull.D11.T)
    np.testing.assert_array_equal(P.B1 @ P.D11.T, Pfull.B1 @ Pfull.D11.T)


@pytest.mark.parametrize("seed", range(3))
def test_hamiltonian_certificate_flips(seed):
    """Just below the norm the Hamiltonian has imaginary-axis eigenvalues; just above it has none."""
    from synthesis.hinf import imaginary_axis_frequencies
    A, B, C, D = _random_stable(np.random.default_rng(20 + seed), n=10)
    pk = hinf_norm_with_peak(A, B, C, D, method="slycot")
    assert imaginary_axis_frequencies(A, B, C, D, pk.gamma * (1 - 1e-5)).size > 0
    assert imaginary_axis_frequencies(A, B, C, D, pk.gamma * (1 + 1e-5)).size == 0


def _two_resonances(zeta=0.002):
    """Two lightly damped modes (1 and 7.3 rad/s) summed: sharp peaks that a sparse start misses."""
    blocks = []
    for wn in (1.0, 7.3):
        blocks.append(np.array([[0.0, 1.0], [-wn ** 2, -2 * zeta * wn]]))
    A = np.block([[blocks[0], np.zeros((2, 2))], [np.zeros((2, 2)), blocks[1]]])
    B = np.array([[0.0], [1.0], [0.0], [1.0]])
    C = np.array([[1.0, 0.0, 1.0, 0.0]])
    return A, B, C, np.zeros((1, 1))


@pytest.mark.parametrize("hint", [7.3 * 0.999, 7.3 * 1.01, 2.5, 40.0])
def test_hints_never_change_the_norm(hint):
    """A hint (right, near, or wrong) only raises the certified lower bound: same norm as without
    hints and as AB13DD."""
    A, B, C, D = _two_resonances()
    ref = hinf_norm(A, B, C, D, method="slycot", tol=1e-10)
    for dt in (None, 0.05):
        Ad, Bd = (A, B) if dt is None else zoh(A, B, dt)
        plain = hinf_norm_with_peak(Ad, Bd, C, D, dt=dt, tol=1e-9)
        hinted = hinf_norm_with_peak(Ad, Bd, C, D, dt=dt, tol=1e-9, hints=[hint])
        assert hinted.gamma == pytest.approx(plain.gamma, rel=3e-9)
        if dt is None:
            assert hinted.gamma == pytest.approx(ref, rel=3e-9)


def test_a_good_hint_certifies_in_one_hamiltonian_test():
    A, B, C, D = _two_resonances()
    plain = hinf_norm_with_peak(A, B, C, D, tol=1e-7)
    hinted = hinf_norm_with_peak(A, B, C, D, tol=1e-7, hints=[plain.omega * (1 + 3e-4)])
    assert plain.iterations >= 2 and hinted.iterations == 1
    assert hinted.gamma == pytest.approx(plain.gamma, rel=2e-7)
