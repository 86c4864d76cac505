"""Exact references (sim.modes): cantilever roots and modes, modal projection, eq. (15)."""

import math

import numpy as np
import pytest

from sim.beam import node_positions
from sim.modes import (cantilever_bc_residuals, cantilever_frequencies, cantilever_mode, cantilever_roots,
                       cantilever_sigma, modal_coefficients, paper_eq15, paper_eq15_shape, paper_ic_coefficients,
                       paper_ic_solution, pinned_sliding_bc_residuals, pinned_sliding_frequencies,
                       pinned_sliding_mode, project_initial_shape, static_load_shape, textbook_cantilever_mode)
from sim.modes import _gauss_panels
from sim.params import BeamParams, ModelSpec
from sim.simulate import simulate

P = BeamParams()


def test_roots_solve_the_frequency_equation():
    s = cantilever_roots(200)
    # residual in the overflow-free form cos(s) + sech(s) (= (cos cosh + 1)/cosh), to the
    # rounding of s itself (|d cos / ds| <= 1, ulp(s) ~ eps s)
    assert np.all(np.abs(np.cos(s) + 1 / np.cosh(s)) <= 4 * np.finfo(float).eps * s)
    # one root per interval ((k-1) pi, k pi), increasing
    k = np.arange(1, 201)
    assert np.all((s > (k - 1) * np.pi) & (s < k * np.pi)) and np.all(np.diff(s) > 0)
    # textbook values (Blevins, Formulas for natural frequency and mode shape, table 8-1)
    np.testing.assert_allclose(s[:5], [1.87510407, 4.69409113, 7.85475744, 10.99554073, 14.13716839],
                               atol=1e-8)
    # asymptote (k - 1/2) pi + (-1)^(k+1) 2 e^{-(k-1/2)pi}
    kk = k[5:20]
    np.testing.assert_allclose(s[5:20], (kk - 0.5) * np.pi + (-1) ** (kk + 1) * 2 * np.exp(-(kk - 0.5) * np.pi),
                               rtol=0, atol=1e-12)


def test_stable_modes_match_textbook_where_it_works_and_textbook_fails_later():
    s = cantilever_roots(20)
    x = np.linspace(0, 1, 501)
    stable = cantilever_mode(s, x)
    text = textbook_cantilever_mode(s, x)
    assert np.max(np.abs(stable[:5] - text[:5])) < 1e-9
    assert np.max(np.abs(stable[15] - text[15])) > 1.0    # all digits lost in the textbook form
    assert np.all(np.isfinite(cantilever_mode(cantilever_roots(3000)[-3:], x)))


def test_modes_satisfy_ode_and_boundary_conditions():
    s = cantilever_roots(100)
    beta = s[:, None]
    x = np.linspace(0, 1, 301)
    phi = cantilever_mode(s, x)
    np.testing.assert_allclose(cantilever_mode(s, x, deriv=4) / beta ** 4, phi, atol=1e-11)
    ends = {d: cantilever_mode(s, [0.0, 1.0], deriv=d) / beta ** d for d in range(4)}
    assert np.max(np.abs(ends[0][:, 0])) < 1e-12 and np.max(np.abs(ends[1][:, 0])) < 1e-12
    assert np.max(np.abs(ends[2][:, 1])) < 1e-12 and np.max(np.abs(ends[3][:, 1])) < 1e-12
    np.testing.assert_allclose(ends[2][:, 0], 2.0, rtol=1e-12)             # phi''(0) = 2 beta^2
    np.testing.assert_allclose(ends[3][:, 0], -2 * cantilever_sigma(s), rtol=1e-12)
    np.testing.assert_allclose(np.abs(ends[0][:, 1]), 2.0, rtol=1e-12)       # |phi(L)| = 2


def test_modes_orthonormal_and_bounded_by_two():
    s = cantilever_roots(80)
    xq, wq = _gauss_panels(1.0, 200)
    phi = cantilever_mode(s, xq)
    G = (phi * wq) @ phi.T
    assert np.max(np.abs(G - np.eye(80))) < 1e-12
    xf = np.linspace(0, 1, 20001)
    assert np.max(np.abs(cantilever_mode(s, xf))) <= 2.0 + 1e-12


def test_paper_ic_coefficients_two_methods_and_their_decay():
    s = cantilever_roots(400)
    closed = paper_ic_coefficients(s)
    quad = modal_coefficients(lambda x: np.sin(1.5 * np.pi * x), s)
    assert np.max(np.abs(closed - quad)) < 1e-13
    # c_k ~ 2 f'(0) / (beta_k^2 L) = 3 pi / s_k^2: the 1/k^2 decay of an incompatible shape
    ratio = closed * s ** 2 / (3 * np.pi)
    pair_mean = 0.5 * (ratio[300:399:2] + ratio[301:400:2])
    assert np.max(np.abs(ratio[300:] - 1)) < 0.05 and np.max(np.abs(pair_mean - 1)) < 1e-3


@pytest.mark.parametrize("K", [100, 1000])
def test_truncation_error_statements(K):
    ms = paper_ic_solution(P, K)
    ref = paper_ic_solution(P, 20000)
    x = np.linspace(0.0, 1.0, 801)
    t = np.array([0.0, 3.7, 20.0])
    diff = ms.evaluate(x, t) - ref.evaluate(x, t)
    # RMS over x (trapezoid) within the Parseval bound at every t; max norm within the estimate
    rms = np.sqrt(np.trapezoid(diff ** 2, x, axis=1) / P.L)
    assert np.all(rms <= ms.l2_truncation_error() * 1.05)
    assert np.max(np.abs(diff)) <= ms.sup_truncation_estimate()
    assert ms.sup_truncation_estimate() == pytest.approx(6 / (math.pi * K), rel=0.05)
    # at t = 0 the series reproduces f away from the root
    f = np.sin(1.5 * np.pi * x)
    assert np.max(np.abs(ms.evaluate(x, 0.0)[0] - f)) < ms.sup_truncation_estimate() + 1e-3 / K


def test_modal_series_against_fine_grid_clamped_fd():
    """Compatible shape, 20 modes vs the clamped stencil at N = 160, 320 over T = 20 s.

    Stated tolerance: 5e-5 m at N = 320 (measured 2.7e-5; the series' truncation
    estimate with 20 modes is 5e-6 m), and the error falls at second order.
    """
    ms = project_initial_shape(static_load_shape, P, 20, df0=0.0)
    assert ms.sup_truncation_estimate() < 1e-5 and ms.l2_truncation_error() < 1e-7
    errs = []
    for n in (160, 320):
        spec = ModelSpec(n=n, bc="clamped")
        x = node_positions(spec)
        tr = simulate(spec, dt=0.05, T=20.0, x0=np.concatenate([static_load_shape(x), np.zeros(n)]))
        errs.append(np.max(np.abs(tr.x[:, :n] - ms.evaluate(x, tr.t))))
    assert errs[1] < 5e-5
    assert 1.8 <= math.log2(errs[0] / errs[1]) <= 2.2


def test_paper_ic_against_clamped_fd_converges_slowly():
    """The incompatible (14): clamped N = 40 vs 160 against 4000 modes (truncation 4.8e-4 m)."""
    ref = paper_ic_solution(P, 4000)
    errs = []
    for n in (40, 160):
        spec = ModelSpec(n=n, bc="clamped")
        tr = simulate(spec, dt=0.05, T=20.0)
        errs.append(np.max(np.abs(tr.x[:, :n] - ref.evaluate(node_positions(spec), tr.t))))
    # measured 0.36 and 0.12 m: converging, but far slower than 16x for 4x N
    assert errs[1] < 0.15 and 2.0 < errs[0] / errs[1] < 8.0


def test_eq15_violates_cantilever_bcs_and_is_a_pinned_sliding_mode():
    L = P.L
    shape = lambda x, d: paper_eq15_shape(x, L, d)  # noqa: E731
    c = cantilever_bc_residuals(shape, L)
    assert c["w(0)"] == 0.0
    assert c["w'(0)"] == pytest.approx(1.5 * np.pi / L)           # != 0: not clamped
    assert c["w''(L)"] == pytest.approx((1.5 * np.pi / L) ** 2)   # != 0: moment at the free end
    ps = pinned_sliding_bc_residuals(shape, L)
    assert max(abs(v) for v in ps.values()) < 1e-12
    # the true cantilever modes do satisfy (2)
    s = cantilever_roots(3)
    for k in range(3):
        r = cantilever_bc_residuals(lambda x, d: cantilever_mode(s[k:k + 1], [x], L, d)[0, 0] / s[k] ** d, L)
        assert max(abs(v) for v in r.values()) < 1e-12
    # shape = mode 2 of the pinned-sliding beam, frequency too
    x = np.linspace(0, L, 101)
    np.testing.assert_allclose(math.sqrt(2) * paper_eq15_shape(x, L), pinned_sliding_mode(2, x, L), atol=1e-15)
    om15 = 9 * np.pi ** 2 * P.b / (4 * L ** 2)
    assert pinned_sliding_frequencies(P, 2)[1] == pytest.approx(om15, rel=1e-14)
    # it solves the PDE (1): b^2 w'''' + w_tt = 0 (w_tt by a central difference in t)
    t, dt = 3.0, 1e-3
    w = paper_eq15(x, [t - dt, t, t + dt], P)
    wtt = (w[0] - 2 * w[1] + w[2]) / dt ** 2
    w4 = paper_eq15_shape(x, L, 4) * np.cos(om15 * t)
    np.testing.assert_allclose(P.b2 * w4 + wtt, 0.0, atol=1e-6)
    # and it is not the cantilever solution: frequency differs from every cantilever mode
    assert np.min(np.abs(cantilever_frequencies(P, 5) - om15)) > 0.004
