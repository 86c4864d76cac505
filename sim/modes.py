"""Exact references: the cantilever modal solution and the paper's eq. (15).

Cantilever (clamped at x = 0, free at x = L), eq. (1)-(2) of the paper
-----------------------------------------------------------------------
Separation of variables gives modes ``phi_k(x)`` with wavenumbers beta_k, the
roots of ``cos(beta L) cosh(beta L) = -1``, and frequencies
``omega_k = b beta_k^2`` (rad/s). The roots are computed here (bracketed in
``((k-1) pi, k pi)`` and refined with Brent's method on the equivalent, overflow
free equation ``cos(s) + 1/cosh(s) = 0``), never typed in.

The textbook shape ``cosh - cos - sigma (sinh - sin)`` subtracts two numbers of
size ``e^{beta x}`` to leave one of size 1 and loses every digit by mode ~13 in
double precision. :func:`cantilever_mode` uses the algebraically identical form
with the growing exponential written relative to the tip::

    phi(x) = a e^{-beta (L - x)} + c e^{-beta x} - cos(beta x) + sigma sin(beta x)

    s = beta L, q = e^{-s}, den = 1 - q^2 + 2 q sin s,
    sigma = (1 + q^2 + 2 q cos s) / den,
    a = (sin s - cos s - q) / den,  c = (1 + sigma) / 2,

in which every term is bounded by 2. Normalisation: ``(1/L) int_0^L phi^2 dx = 1``
(the textbook normalisation; then ``|phi_k(L)| = 2``).

Modal projection
----------------
An initial shape f (zero initial velocity) has ``w(x, t) = sum_k c_k phi_k(x)
cos(omega_k t)`` with ``c_k = (1/L) int f phi_k dx``. If f violates the clamped
conditions the coefficients decay slowly: integrating by parts four times,
``(beta^4 L) c_k = 2 beta^2 f'(0) + 2 sigma beta^3 f(0) + [f'' phi' - f''' phi](L)
+ int f'''' phi``, so ``c_k ~ 2 f'(0) / (beta_k^2 L) = O(1/k^2)`` when
``f'(0) != 0``. The paper's initial condition (14), ``f = sin(3 pi x / 2L)``, has
``f'(0) = 3 pi / 2L``: its coefficients fall like ``3 pi / (beta_k L)^2``, the
truncated series after K modes is off by about ``6 / (pi K)`` in the max norm
(``1.9e-3`` at K = 1000) and ``O(K^{-3/2})`` in L2, and the modal energy
``sum c_k^2 omega_k^2`` diverges: (14) has infinite elastic energy in the
cantilever's energy space, its velocity series does not converge for t > 0, and
any discretisation of it converges in displacement only. :class:`ModalSolution`
reports the L2 truncation error exactly (Parseval) and a max-norm estimate.

The paper's eq. (15)
--------------------
``w = sin(3 pi x / 2L) cos(9 pi^2 b t / 4L^2)`` satisfies the PDE (1) but not the
cantilever conditions (2): ``w'(0) = 3 pi / 2L != 0`` and ``w''(L) = (3 pi / 2L)^2
!= 0``. It satisfies ``w(0) = w''(0) = 0`` (pinned) and ``w'(L) = w'''(L) = 0``
(sliding): it is the second mode of the pinned-sliding beam, whose modes are
``sin((k - 1/2) pi x / L)`` with ``omega_k = b ((k - 1/2) pi / L)^2``. That beam is
the continuum limit of the paper's matrix A_h (eq. 5), whose eigenpairs are known
in closed form (:func:`paper_discrete_frequencies`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from common.errors import ParameterError
from sim.params import BeamParams, ModelSpec

__all__ = [
    "cantilever_roots", "cantilever_wavenumbers", "cantilever_frequencies", "cantilever_sigma",
    "cantilever_mode", "textbook_cantilever_mode", "modal_coefficients", "paper_ic_coefficients",
    "ModalSolution", "project_initial_shape", "paper_ic_solution",
    "paper_eq15", "paper_eq15_shape", "cantilever_bc_residuals", "pinned_sliding_bc_residuals",
    "pinned_sliding_frequencies", "pinned_sliding_mode", "paper_discrete_frequencies",
    "CANTILEVER_SUP_PHI", "static_load_shape",
]

#: sup over x in [0, L] and k of |phi_k(x)| for the normalised cantilever modes:
#: attained at the free end, |phi_k(L)| = 2 (checked by the tests on a fine grid).
CANTILEVER_SUP_PHI = 2.0


def _check_count(name, k):
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ParameterError(name, k, "must be an integer >= 1")
    return int(k)


def cantilever_roots(n_modes: int) -> np.ndarray:
    """Dimensionless roots s_k = beta_k L of ``cos(s) cosh(s) = -1``, k = 1..n_modes.

    Root k is the unique zero of ``g(s) = cos(s) + 1/cosh(s)`` in ``((k-1) pi, k pi)``:
    g alternates sign at the multiples of pi (``|1/cosh| < 1`` there) and is
    monotone in between. Brent's method to ``rtol = 4 eps`` for k <= 30; beyond, where
    ``1/cosh(s) < 1e-40``, four vectorised Newton steps from ``(k - 1/2) pi`` (the two agree
    to 2e-16 relative). For k >= ~25 the root equals ``(k - 1/2) pi`` to double precision.

    Returns
    -------
    ndarray, shape (n_modes,)
    """
    n_modes = _check_count("n_modes", n_modes)

    def g(s):
        return math.cos(s) + 1.0 / math.cosh(s) if s < 700.0 else math.cos(s)

    out = np.empty(n_modes)
    if n_modes > 30:
        # beyond k = 30, 1/cosh(s) < 1e-40: vectorised Newton from (k - 1/2) pi, which is
        # already inside the basin (|g''| <= 1 and |g'| ~ 1 near the root)
        s = (np.arange(31, n_modes + 1) - 0.5) * math.pi
        for _ in range(4):
            sech = np.where(s < 700.0, 1.0 / np.cosh(np.minimum(s, 700.0)), 0.0)
            s = s - (np.cos(s) + sech) / (-np.sin(s) - sech * np.tanh(s))
        out[30:] = s
    for k in range(1, min(n_modes, 30) + 1):
        lo, hi = (k - 1) * math.pi, k * math.pi
        if k == 1:
            lo = 0.5 * math.pi  # g(0) = 2 > 0, g(pi/2) = sech(pi/2) > 0: root in (pi/2, pi)
        out[k - 1] = scipy.optimize.brentq(g, lo, hi, xtol=1e-300, rtol=4 * np.finfo(float).eps,
                                           maxiter=200)
    return out


def cantilever_wavenumbers(params: BeamParams, n_modes: int) -> np.ndarray:
    """beta_k = s_k / L, 1/m, shape (n_modes,)."""
    return cantilever_roots(n_modes) / params.L


def cantilever_frequencies(params: BeamParams, n_modes: int) -> np.ndarray:
    """Exact natural frequencies omega_k = b beta_k^2 of the cantilever, rad/s, shape (n_modes,)."""
    return params.b * cantilever_wavenumbers(params, n_modes) ** 2


def _coefficients(s):
    s = np.asarray(s, dtype=float)
    q = np.exp(-s)
    den = 1.0 - q * q + 2.0 * q * np.sin(s)
    sigma = (1.0 + q * q + 2.0 * q * np.cos(s)) / den
    a = (np.sin(s) - np.cos(s) - q) / den
    c = 0.5 * (1.0 + sigma)
    return sigma, a, c


def cantilever_sigma(s) -> np.ndarray:
    """sigma_k = (cosh s + cos s)/(sinh s + sin s) at s = beta_k L, computed without overflow."""
    return _coefficients(s)[0]


def cantilever_mode(s, x, L: float = 1.0, deriv: int = 0) -> np.ndarray:
    """Normalised cantilever mode shapes (or a derivative) in the numerically stable form.

    Parameters
    ----------
    s : array_like, shape (K,)
        Dimensionless roots beta_k L (:func:`cantilever_roots`).
    x : array_like, shape (P,)
        Positions in [0, L], m.
    L : float
        Length, m.
    deriv : int
        Order of the x-derivative (0..4).

    Returns
    -------
    ndarray, shape (K, P)
        ``d^deriv phi_k / dx^deriv (x)``, in 1/m^deriv; ``(1/L) int phi_k^2 = 1``.
    """
    s = np.atleast_1d(np.asarray(s, dtype=float))
    x = np.atleast_1d(np.asarray(x, dtype=float))
    sigma, a, c = _coefficients(s)
    beta = (s / L)[:, None]
    bx = beta * x[None, :]
    ph = deriv * math.pi / 2
    val = (a[:, None] * np.exp(-(beta * L - bx)) + (-1) ** deriv * c[:, None] * np.exp(-bx)
           - np.cos(bx + ph) + sigma[:, None] * np.sin(bx + ph))
    return beta ** deriv * val


def textbook_cantilever_mode(s, x, L: float = 1.0) -> np.ndarray:
    """``cosh - cos - sigma (sinh - sin)`` evaluated literally (unstable; for comparison only).

    Returns
    -------
    ndarray, shape (K, P)
    """
    s = np.atleast_1d(np.asarray(s, dtype=float))
    x = np.atleast_1d(np.asarray(x, dtype=float))
    sigma = ((np.cosh(s) + np.cos(s)) / (np.sinh(s) + np.sin(s)))[:, None]
    bx = (s / L)[:, None] * x[None, :]
    return np.cosh(bx) - np.cos(bx) - sigma * (np.sinh(bx) - np.sin(bx))


def _gauss_panels(L, n_panels, order=16):
    g, wg = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, L, n_panels + 1)
    mid = 0.5 * (edges[1:] + edges[:-1])[:, None]
    half = 0.5 * (edges[1:] - edges[:-1])[:, None]
    return (mid + half * g[None, :]).ravel(), (half * wg[None, :]).ravel()


def modal_coefficients(f, s, L: float = 1.0, n_panels: int | None = None) -> np.ndarray:
    """c_k = (1/L) int_0^L f(x) phi_k(x) dx by composite 16-point Gauss-Legendre quadrature.

    Parameters
    ----------
    f : callable
        Vectorised initial shape, m, of positions in m.
    s : array_like, shape (K,)
        Roots beta_k L.
    L : float
        Length, m.
    n_panels : int, optional
        Quadrature panels; default ``max(32, 2 K)`` (at least 4 panels per
        oscillation of the highest mode, so the rule is exact to rounding for smooth f).

    Returns
    -------
    ndarray, shape (K,), m
    """
    s = np.atleast_1d(np.asarray(s, dtype=float))
    n_panels = max(32, 2 * s.size) if n_panels is None else int(n_panels)
    xq, wq = _gauss_panels(L, n_panels)
    fq = np.asarray(f(xq), dtype=float)
    out = np.empty(s.size)
    chunk = max(1, 2_000_000 // xq.size)  # bound the (modes x points) work array
    for i in range(0, s.size, chunk):
        out[i:i + chunk] = cantilever_mode(s[i:i + chunk], xq, L) @ (wq * fq) / L
    return out


def paper_ic_coefficients(s, L: float = 1.0) -> np.ndarray:
    """Closed-form modal coefficients of the paper's initial shape f = sin(3 pi x / 2L).

    Since ``f'''' = p^4 f`` (p = 3 pi / 2L) and ``phi'''' = beta^4 phi``, four
    integrations by parts give ``(beta^4 - p^4) int f phi = [f phi''' - f' phi''
    + f'' phi' - f''' phi]_0^L``; with ``phi(0) = phi'(0) = phi''(L) = phi'''(L) = 0``,
    ``phi''(0) = 2 beta^2``, ``f(0) = f'(L) = f'''(L) = 0`` this is
    ``2 beta^2 p + p^2 phi'(L)``.

    Returns
    -------
    ndarray, shape (K,), m (per unit amplitude)
    """
    s = np.atleast_1d(np.asarray(s, dtype=float))
    p = 1.5 * math.pi / L
    beta = s / L
    dphi_L = cantilever_mode(s, [L], L, deriv=1)[:, 0]
    return (2.0 * beta ** 2 * p + p ** 2 * dphi_L) / (L * (beta ** 4 - p ** 4))


@dataclass(frozen=True)
class ModalSolution:
    """Truncated modal series ``w(x, t) = sum_k c_k phi_k(x) cos(omega_k t)`` of the cantilever.

    Attributes
    ----------
    s : ndarray, shape (K,)
        Roots beta_k L.
    omega : ndarray, shape (K,)
        Frequencies, rad/s.
    coeffs : ndarray, shape (K,)
        Modal coefficients c_k, m.
    L : float
        Length, m.
    f_norm2 : float
        ``(1/L) int f^2``, m^2 (for the Parseval truncation error).
    asymptote : float
        ``lim |c_k| beta_k^2``, 1/m (``2 |f'(0)| / L``), for the max-norm tail estimate.
    """

    s: np.ndarray
    omega: np.ndarray
    coeffs: np.ndarray
    L: float
    f_norm2: float
    asymptote: float

    @property
    def n_modes(self) -> int:
        return int(self.s.size)

    def evaluate(self, x, t) -> np.ndarray:
        """w(x, t), m, shape (len(t), len(x)) for x in m, t in s."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        t = np.atleast_1d(np.asarray(t, dtype=float))
        Phi = cantilever_mode(self.s, x, self.L)               # (K, P)
        C = np.cos(np.outer(t, self.omega)) * self.coeffs        # (T, K)
        return C @ Phi

    def l2_truncation_error(self) -> float:
        """RMS error ``sqrt((1/L) int (w - w_K)^2 dx)`` of the truncation, m, bound for all t.

        Parseval: the discarded modes carry ``(1/L)||f||^2 - sum c_k^2`` at t = 0 and
        ``sum_{k>K} c_k^2 cos^2(omega_k t)`` at t, never more. Resolved down to about
        ``sqrt(eps) ||f||`` (1e-8 m for a unit shape): the difference of two sums cancels.
        """
        return float(math.sqrt(max(self.f_norm2 - float(np.sum(self.coeffs ** 2)), 0.0)))

    def sup_truncation_estimate(self) -> float:
        """Estimate of ``max_x |w - w_K|``, m: ``2 sum_{k>K} |c_k|`` with ``|c_k| ~ asymptote / beta_k^2``.

        Uses ``|phi_k| <= 2``, ``sum_{k>K} 1/(k - 1/2)^2 <= 1/(K - 1/2)`` and the larger
        of ``asymptote`` and ``max |c_k| beta_k^2`` over the last ten kept modes (conservative
        for shapes that meet the clamped conditions, whose c_k fall faster); an estimate,
        not a bound, because it extrapolates the coefficient law.
        """
        beta2 = (self.s[-10:] / self.L) ** 2
        rate = max(self.asymptote, float(np.max(np.abs(self.coeffs[-10:]) * beta2)))
        tail = rate * (self.L / math.pi) ** 2 / (self.n_modes - 0.5)
        return float(CANTILEVER_SUP_PHI * tail)


def project_initial_shape(f, params: BeamParams, n_modes: int, df0: float | None = None,
                          n_panels: int | None = None) -> ModalSolution:
    """Modal projection of an initial shape f (zero initial velocity) on the first n_modes.

    Parameters
    ----------
    f : callable
        Vectorised shape, m.
    params : BeamParams
    n_modes : int
    df0 : float, optional
        f'(0) (dimensionless slope); default by a central difference. Only used for
        the max-norm truncation estimate.
    n_panels : int, optional
        Quadrature panels (:func:`modal_coefficients`).
    """
    n_modes = _check_count("n_modes", n_modes)
    L = params.L
    s = cantilever_roots(n_modes)
    c = modal_coefficients(f, s, L, n_panels)
    xq, wq = _gauss_panels(L, max(32, n_panels or 0))
    f_norm2 = float(np.sum(wq * np.asarray(f(xq), dtype=float) ** 2) / L)
    if df0 is None:
        hh = 1e-6 * L
        df0 = float((np.asarray(f(np.array([hh])))[0] - np.asarray(f(np.array([-hh])))[0]) / (2 * hh))
    return ModalSolution(s=s, omega=params.b * (s / L) ** 2, coeffs=c, L=L, f_norm2=f_norm2,
                         asymptote=2.0 * abs(df0) / L)


def paper_ic_solution(params: BeamParams, n_modes: int = 2000) -> ModalSolution:
    """The exact cantilever response to the paper's initial condition (14), closed-form c_k."""
    n_modes = _check_count("n_modes", n_modes)
    L = params.L
    s = cantilever_roots(n_modes)
    p = 1.5 * math.pi / L
    return ModalSolution(s=s, omega=params.b * (s / L) ** 2, coeffs=paper_ic_coefficients(s, L), L=L,
                         f_norm2=0.5 - math.sin(3 * math.pi) / (4 * p * L),  # (1/L) int sin^2(px)
                         asymptote=2.0 * p / L)


def static_load_shape(x, L: float = 1.0, deriv: int = 0) -> np.ndarray:
    """Static deflection of a cantilever under uniform load, scaled to a unit tip deflection, m.

    ``f(x) = x^2 (6 L^2 - 4 L x + x^2) / (3 L^4)`` meets all four cantilever conditions (2),
    so its modal coefficients fall like ``1/k^5`` (the fourth derivative ``8 / L^4`` is
    constant): a *compatible* initial shape, against which a discretisation converges at
    its full order. ``deriv`` (0..4) selects a derivative, 1/m^deriv.
    """
    x = np.asarray(x, dtype=float)
    polys = (lambda: x ** 2 * (6 * L ** 2 - 4 * L * x + x ** 2),
             lambda: 12 * L ** 2 * x - 12 * L * x ** 2 + 4 * x ** 3,
             lambda: 12 * L ** 2 - 24 * L * x + 12 * x ** 2,
             lambda: -24 * L + 24 * x,
             lambda: 24.0 + 0.0 * x)
    if isinstance(deriv, bool) or not isinstance(deriv, (int, np.integer)) or not 0 <= deriv <= 4:
        raise ParameterError("deriv", deriv, "must be an integer 0..4")
    return polys[deriv]() / (3 * L ** 4)


# ----------------------------------------------------------------------------------------------
# The paper's eq. (15) and the pinned-sliding beam

def paper_eq15_shape(x, L: float = 1.0, deriv: int = 0) -> np.ndarray:
    """Spatial factor of eq. (15), ``sin(3 pi x / 2L)``, or its derivative (1/m^deriv), shape of x."""
    p = 1.5 * math.pi / L
    return p ** deriv * np.sin(p * np.asarray(x, dtype=float) + deriv * math.pi / 2)


def paper_eq15(x, t, params: BeamParams) -> np.ndarray:
    """Eq. (15) as printed: ``sin(3 pi x / 2L) cos(9 pi^2 b t / 4L^2)``, m, shape (len(t), len(x))."""
    L = params.L
    x = np.atleast_1d(np.asarray(x, dtype=float))
    t = np.atleast_1d(np.asarray(t, dtype=float))
    om = 9.0 * math.pi ** 2 * params.b / (4.0 * L ** 2)
    return np.cos(om * t)[:, None] * paper_eq15_shape(x, L)[None, :]


def cantilever_bc_residuals(shape, L: float = 1.0) -> dict:
    """The four cantilever conditions (2) of a shape ``shape(x, deriv)``: all 0 for a cantilever mode.

    Returns
    -------
    dict
        ``w(0)`` (m), ``w'(0)`` (1), ``w''(L)`` (1/m), ``w'''(L)`` (1/m^2).
    """
    return {"w(0)": float(shape(0.0, 0)), "w'(0)": float(shape(0.0, 1)),
            "w''(L)": float(shape(L, 2)), "w'''(L)": float(shape(L, 3))}


def pinned_sliding_bc_residuals(shape, L: float = 1.0) -> dict:
    """The pinned (x = 0) - sliding (x = L) conditions: ``w(0), w''(0), w'(L), w'''(L)``."""
    return {"w(0)": float(shape(0.0, 0)), "w''(0)": float(shape(0.0, 2)),
            "w'(L)": float(shape(L, 1)), "w'''(L)": float(shape(L, 3))}


def pinned_sliding_frequencies(params: BeamParams, n_modes: int, length: float | None = None) -> np.ndarray:
    """omega_k = b ((k - 1/2) pi / Lambda)^2 of a pinned-sliding beam of length Lambda (default L), rad/s."""
    n_modes = _check_count("n_modes", n_modes)
    lam = params.L if length is None else float(length)
    return params.b * ((np.arange(1, n_modes + 1) - 0.5) * math.pi / lam) ** 2


def pinned_sliding_mode(k: int, x, length: float = 1.0, deriv: int = 0) -> np.ndarray:
    """Normalised pinned-sliding mode ``sqrt(2) sin((k - 1/2) pi x / Lambda)`` or its derivative."""
    k = _check_count("k", k)
    p = (k - 0.5) * math.pi / length
    return math.sqrt(2.0) * p ** deriv * np.sin(p * np.asarray(x, dtype=float) + deriv * math.pi / 2)


def paper_discrete_frequencies(spec: ModelSpec) -> np.ndarray:
    """Closed-form eigen-frequencies of the paper's matrix (bc = "paper"), rad/s, shape (N,).

    The eigenvectors of A_h (eq. 5) are ``sin(theta_k j)``, ``theta_k = (k - 1/2) pi / (N + 1/2)``
    (odd about node 0, even about node N + 1/2: the ghost points of eq. 4), with eigenvalues
    ``16 sin^4(theta_k / 2)``. Hence ``omega_k = (4 b / h^2) sin^2(theta_k / 2)``
    ``= b ((k - 1/2) pi / (L + h/2))^2 (1 + O(h^2))``: a second-order approximation of the
    pinned-sliding beam of length L + h/2, first order for length L.
    """
    n, h = spec.n, spec.h
    theta = (np.arange(1, n + 1) - 0.5) * math.pi / (n + 0.5)
    return 4.0 * spec.params.b / h ** 2 * np.sin(theta / 2) ** 2
