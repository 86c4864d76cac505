"""The semi-discrete beam (sim.beam): stencils, symmetry, spectrum, convergence, damping, energy."""

import numpy as np
import pytest

from sim.beam import (curvature_factor, energy, mass_weights, natural_frequencies, node_positions,
                      state_space, stencil, stiffness)
from sim.modes import cantilever_frequencies, paper_discrete_frequencies, pinned_sliding_frequencies
from sim.params import BeamParams, ModelSpec
from sim.simulate import simulate


def printed_A_h(n):
    """A_h typed from eq. (5) of the paper: rows 5 -4 1 / -4 6 -4 1 / 1 -4 6 -4 1 ... / 1 -4 6 -3 / 1 -3 2."""
    A = np.zeros((n, n))
    A[0, :3] = [5, -4, 1]
    A[1, :4] = [-4, 6, -4, 1]
    for j in range(2, n - 2):
        A[j, j - 2:j + 3] = [1, -4, 6, -4, 1]
    A[n - 2, n - 4:] = [1, -4, 6, -3]
    A[n - 1, n - 3:] = [1, -3, 2]
    return A


def stencil_from_ghosts(n, ghosts):
    """Eliminate ghost points from the central fourth difference (3) row by row.

    ``ghosts`` maps a ghost index (-1, 0, N+1, N+2) to its coefficient vector over w_1..w_N.
    """
    def vec(j):
        if 1 <= j <= n:
            e = np.zeros(n)
            e[j - 1] = 1.0
            return e
        return ghosts(j)
    return np.array([vec(j + 2) - 4 * vec(j + 1) + 6 * vec(j) - 4 * vec(j - 1) + vec(j - 2)
                     for j in range(1, n + 1)])


def paper_ghosts(n):
    """Eq. (4): w_0 = 0, w_-1 = -w_1, w_N+1 = w_N, w_N+2 = w_N-1."""
    e = np.eye(n)
    return lambda j: {0: 0 * e[0], -1: -e[0], n + 1: e[n - 1], n + 2: e[n - 2]}[j]


def clamped_ghosts(n):
    """w_0 = 0, w_-1 = w_1 (w'(0) = 0); w_N+1 = 2w_N - w_N-1 (w''(L) = 0), w_N+2 from w'''(L) = 0."""
    e = np.eye(n)
    wn1 = 2 * e[n - 1] - e[n - 2]
    # central third difference at N: w_N+2 - 2 w_N+1 + 2 w_N-1 - w_N-2 = 0
    wn2 = 2 * wn1 - 2 * e[n - 2] + e[n - 3]
    return lambda j: {0: 0 * e[0], -1: e[0], n + 1: wn1, n + 2: wn2}[j]


@pytest.mark.parametrize("n", [4, 5, 6, 7, 10, 40])
def test_paper_stencil_is_the_printed_matrix(n):
    np.testing.assert_array_equal(stencil(n, "paper"), printed_A_h(n))
    # and the printed matrix is what the ghost points (4) give
    np.testing.assert_array_equal(stencil_from_ghosts(n, paper_ghosts(n)), printed_A_h(n))


@pytest.mark.parametrize("n", [4, 5, 8, 40])
def test_clamped_stencil_from_its_ghost_points(n):
    A = stencil(n, "clamped")
    np.testing.assert_array_equal(A, stencil_from_ghosts(n, clamped_ghosts(n)))
    assert list(A[0, :3]) == [7, -4, 1]
    assert list(A[n - 2, n - 3:]) == [-4, 5, -2] and A[n - 2, n - 4] == 1
    assert list(A[n - 1, n - 3:]) == [2, -4, 2]


@pytest.mark.parametrize("bc", ["paper", "clamped"])
@pytest.mark.parametrize("n", [4, 9, 40])
def test_mass_weighted_stencil_symmetric_positive_definite(bc, n):
    A = stencil(n, bc)
    m = mass_weights(n, bc)
    MA = m[:, None] * A
    np.testing.assert_array_equal(MA, MA.T)
    assert np.linalg.eigvalsh(MA).min() > 0
    if bc == "clamped":
        assert not np.array_equal(A, A.T)           # needs the weighting
        np.testing.assert_array_equal(m, np.r_[np.ones(n - 1), 0.5])
    G, c = curvature_factor(n, bc)                 # strain-energy factorisation
    np.testing.assert_array_equal(G.T @ (c[:, None] * G), MA)


@pytest.mark.parametrize("bc", ["paper", "clamped"])
@pytest.mark.parametrize("n", [10, 40])
def test_undamped_eigenvalues_on_imaginary_axis(bc, n):
    A, B, C, D = state_space(ModelSpec(n=n, bc=bc))
    lam = np.linalg.eigvals(A)
    assert np.max(np.abs(lam.real)) <= 1e-9 * np.max(np.abs(lam))
    # two methods: |Im lambda| of A and the SVD-based natural frequencies
    om = np.sort(np.abs(lam.imag))[::2]
    np.testing.assert_allclose(om, natural_frequencies(ModelSpec(n=n, bc=bc)), rtol=1e-8)
    assert B.shape == (2 * n, n) and np.array_equal(B[n:], np.eye(n)) and not B[:n].any()
    assert np.array_equal(C, np.eye(2 * n)) and np.array_equal(D, B)


def test_orientation_numbers():
    # the paper's matrix: omega_1 = 0.0642 rad/s at N = 40, exact cantilever 0.0938
    assert natural_frequencies(ModelSpec(n=40))[0] == pytest.approx(0.0642, abs=5e-5)
    assert natural_frequencies(ModelSpec(n=40, bc="clamped"))[0] == pytest.approx(0.0938, abs=5e-5)
    assert cantilever_frequencies(BeamParams(), 1)[0] == pytest.approx(0.0938, abs=5e-5)
    # top mode ~ 4 b / h^2 = 171 rad/s at N = 40
    spec = ModelSpec(n=40)
    assert natural_frequencies(spec)[-1] == pytest.approx(4 * spec.params.b / spec.h ** 2, rel=2e-3)


@pytest.mark.parametrize("n", [10, 40, 160])
def test_paper_matrix_closed_form_spectrum(n):
    spec = ModelSpec(n=n)
    np.testing.assert_allclose(natural_frequencies(spec), paper_discrete_frequencies(spec), rtol=1e-10)
    # eigenvectors sin(theta_k j), theta_k = (k - 1/2) pi / (N + 1/2)
    j = np.arange(1, n + 1)
    A = stencil(n)
    for k in (1, 2, n):
        th = (k - 0.5) * np.pi / (n + 0.5)
        v = np.sin(th * j)
        np.testing.assert_allclose(A @ v, 16 * np.sin(th / 2) ** 4 * v, atol=1e-12)


def _orders(bc, ns, ref_fn, modes=3):
    e = [np.abs(natural_frequencies(ModelSpec(n=n, bc=bc))[:modes] / ref_fn(n) - 1) for n in ns]
    return np.log2(e[0] / e[1])


@pytest.mark.parametrize("pair", [(20, 40), (40, 80)])
def test_clamped_second_order_against_computed_roots(pair):
    exact = cantilever_frequencies(BeamParams(), 3)
    p = _orders("clamped", pair, lambda n: exact)
    assert np.all((p >= 1.8) & (p <= 2.2)), p


@pytest.mark.parametrize("pair", [(20, 40), (40, 80)])
def test_paper_matrix_is_second_order_for_pinned_sliding_of_length_L_plus_half_h(pair):
    P = BeamParams()
    p = _orders("paper", pair, lambda n: pinned_sliding_frequencies(P, 3, length=P.L * (1 + 0.5 / n)))
    assert np.all((p >= 1.8) & (p <= 2.2)), p
    # against length L it is first order, against the cantilever it does not converge (mode 1)
    p1 = _orders("paper", pair, lambda n: pinned_sliding_frequencies(P, 3))
    assert np.all((p1 > 0.8) & (p1 < 1.2)), p1
    exact = cantilever_frequencies(P, 1)[0]
    for n in pair:
        assert natural_frequencies(ModelSpec(n=n))[0] / exact - 1 < -0.29


@pytest.mark.parametrize("bc", ["paper", "clamped"])
def test_kelvin_voigt_and_modal_damping(bc):
    n = 12
    om = natural_frequencies(ModelSpec(n=n, bc=bc))
    tau = 0.004
    lam = np.linalg.eigvals(state_space(ModelSpec(n=n, bc=bc, damping=tau))[0])
    # each mode: s^2 + tau w^2 s + w^2 = 0, Re s = -tau w^2 / 2 (underdamped here: tau w_max < 2)
    assert tau * om[-1] < 2
    np.testing.assert_allclose(np.sort(-lam.real)[::2], np.sort(tau * om ** 2 / 2), rtol=1e-7)
    zeta = 0.05
    lam = np.linalg.eigvals(state_space(ModelSpec(n=n, bc=bc, damping=zeta, damping_model="modal"))[0])
    np.testing.assert_allclose(np.sort(-lam.real)[::2], np.sort(zeta * om), rtol=1e-7)
    np.testing.assert_allclose(np.sort(np.abs(lam))[::2], np.sort(om), rtol=1e-7)


@pytest.mark.parametrize("bc", ["paper", "clamped"])
def test_energy_conserved_by_exact_discretisation_and_decays_with_damping(bc):
    spec = ModelSpec(n=40, bc=bc)
    e = energy(spec, simulate(spec, dt=0.01, T=20.0).x)
    assert np.max(np.abs(e / e[0] - 1)) < 1e-10
    # mild damping: modal zeta = 0.02 removes only ~1 - exp(-2 zeta omega_1 T) ~ 5 % of the
    # fundamental's energy in 20 s, so the check is a strict monotone decrease plus >= 1 %
    for d, model, ratio in ((0.002, "kelvin_voigt", 0.99), (0.02, "modal", 0.99)):
        sd = spec.replace(damping=d, damping_model=model)
        e = energy(sd, simulate(sd, dt=0.01, T=20.0).x)
        assert np.all(np.diff(e) < 0)
        assert e[-1] < ratio * e[0]


def test_energy_is_the_weighted_quadratic_form():
    spec = ModelSpec(n=6, bc="clamped")
    rng = np.random.default_rng(0)
    x = rng.standard_normal(12)
    m = mass_weights(6, "clamped")
    expect = 0.5 * x[6:] @ (m * x[6:]) + 0.5 * x[:6] @ (m[:, None] * stiffness(spec)) @ x[:6]
    assert energy(spec, x) == pytest.approx(expect, rel=1e-14)
    assert energy(spec, np.vstack([x, 2 * x])) == pytest.approx([expect, 4 * expect], rel=1e-14)


def test_node_positions_and_units():
    spec = ModelSpec(n=40)
    np.testing.assert_allclose(node_positions(spec), np.arange(1, 41) / 40)
    # b^2 = E I / (rho A_c) from Table I in SI
    assert spec.params.b2 == pytest.approx(5.0e3 * 30.7e-8 / (1.1e3 * 19.6e-4), rel=1e-15)
    np.testing.assert_allclose(stiffness(spec), spec.params.b2 * 40 ** 4 * stencil(40))
