"""H-infinity norm of a stable LTI system by two independent methods.

* ``method="bbbs"`` (default): the Boyd-Balakrishnan / Bruinsma-Steinbuch
  two-step algorithm written here. A lower bound comes from evaluating
  ``sigma_max(G(j w))`` at chosen frequencies; gamma is certified as an upper
  bound when the Hamiltonian ``H(gamma)`` has no purely imaginary eigenvalue.
  Each iteration raises the lower bound to the largest gain at the midpoints of
  the frequency intervals where ``sigma_max > gamma``; it stops when
  ``(1 + 2 tol) * lower`` is certified. The returned value is the lower bound
  (an attained gain), within relative ``2 tol`` of the norm.
* ``method="slycot"``: SLICOT AB13DD through slycot (the routine behind
  python-control's ``linfnorm``).

Discrete-time systems (``dt`` given) are mapped to continuous time by the
bilinear transform ``z = (1 + s) / (1 - s)``, which preserves the norm exactly
(``z = e^{j theta}`` <-> ``s = j tan(theta / 2)``); slycot takes them natively.

An unstable (or marginally stable) system has an infinite H-infinity norm: the
functions return ``inf`` and warn with :class:`common.errors.UnstableLoopWarning`.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import scipy.linalg

from common.errors import ParameterError, SolverError, UnstableLoopWarning

__all__ = ["hamiltonian", "imaginary_axis_frequencies", "imaginary_eigen_frequencies", "HinfPeak", "hinf_norm",
           "hinf_norm_with_peak", "closed_loop_norm", "freq_response",
           "sigma_max_curve", "is_stable", "bilinear_to_continuous", "METHODS"]

METHODS = ("bbbs", "slycot")

#: A continuous loop counts as stable when every eigenvalue has Re < -STAB_TOL * max(1, |lambda|).
STAB_TOL = 1e-12


@dataclasses.dataclass
class HinfPeak:
    """The H-infinity norm and where it is attained.

    Attributes
    ----------
    gamma : float
        The norm (an attained gain ``sigma_max(G(point))``), inf if unstable.
    omega : float
        Peak frequency, rad/s (inf: the peak is the feedthrough D at infinite
        frequency; for discrete systems the Nyquist frequency is ``pi / dt``).
    point : complex
        Where G is evaluated: ``j omega`` (continuous) or ``exp(j omega dt)`` (discrete);
        ``inf`` for the feedthrough.
    u : ndarray, shape (p,), complex
        Left singular vector of ``G(point)`` for ``gamma``.
    v : ndarray, shape (m,), complex
        Right singular vector.
    upper : float
        Certified upper bound (``<= (1 + 2 tol) gamma``).
    iterations : int
        Hamiltonian eigenvalue problems solved.
    """

    gamma: float
    omega: float
    point: complex
    u: np.ndarray
    v: np.ndarray
    upper: float
    iterations: int = 0


def _as_system(A, B, C, D):
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float)
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n or D.shape != (C.shape[0], B.shape[1]):
        raise ParameterError("system", (A.shape, B.shape, C.shape, D.shape), "inconsistent state-space sizes")
    for name, M in (("A", A), ("B", B), ("C", C), ("D", D)):
        if not np.all(np.isfinite(M)):
            raise ParameterError(name, "non-finite", "state-space matrix holds NaN or inf")
    return A, B, C, D


def is_stable(A, dt: float | None = None, *, eigenvalues=None) -> bool:
    """Asymptotic stability: Re(lambda) < 0 (continuous) or |lambda| < 1 (discrete, ``dt`` given).

    ``eigenvalues``: those of A if already computed (A is then not decomposed again)."""
    lam = np.linalg.eigvals(np.asarray(A, dtype=float)) if eigenvalues is None else eigenvalues
    if dt is None:
        return bool(np.all(lam.real < -STAB_TOL * np.maximum(1.0, np.abs(lam))))
    return bool(np.max(np.abs(lam)) < 1.0 - 1e-13)


def bilinear_to_continuous(Ad, Bd, Cd, Dd):
    """Continuous system with the same H-infinity norm as a discrete one.

    With ``s = (z - 1) / (z + 1)``: ``A = (Ad + I)^-1 (Ad - I)``,
    ``B = sqrt2 (Ad + I)^-1 Bd``, ``C = sqrt2 Cd (Ad + I)^-1``,
    ``D = Dd - Cd (Ad + I)^-1 Bd``. Requires no eigenvalue of Ad at -1.
    """
    n = Ad.shape[0]
    F = Ad + np.eye(n)
    lu = scipy.linalg.lu_factor(F)
    A = scipy.linalg.lu_solve(lu, Ad - np.eye(n))
    FB = scipy.linalg.lu_solve(lu, Bd)
    CF = scipy.linalg.lu_solve(lu, Cd.T, trans=1).T
    return A, math.sqrt(2.0) * FB, math.sqrt(2.0) * CF, Dd - Cd @ FB


def freq_response(A, B, C, D, point: complex) -> np.ndarray:
    """``G(point) = C (point I - A)^-1 B + D``, shape (p, m), complex; ``point = inf`` gives D."""
    if np.isinf(point):
        return np.asarray(D, dtype=complex)
    n = A.shape[0]
    X = np.linalg.solve(point * np.eye(n) - A, B.astype(complex))
    return C @ X + D


def sigma_max_curve(A, B, C, D, omegas, dt: float | None = None) -> np.ndarray:
    """``sigma_max(G(j w))`` (or ``G(e^{j w dt})``) on a frequency grid (rad/s), shape (len(omegas),)."""
    A, B, C, D = _as_system(A, B, C, D)
    out = np.empty(len(omegas))
    for k, w in enumerate(omegas):
        pt = 1j * w if dt is None else np.exp(1j * w * dt)
        out[k] = np.linalg.norm(freq_response(A, B, C, D, pt), 2)
    return out


def hamiltonian(A, B, C, D, gamma: float) -> np.ndarray:
    """The Hamiltonian ``H(gamma)`` (2n x 2n) whose imaginary-axis eigenvalues ``j w`` are the
    frequencies where ``sigma(G(j w)) = gamma``; requires ``gamma > sigma_max(D)``."""
    m, p = B.shape[1], C.shape[0]
    R = D.T @ D - gamma ** 2 * np.eye(m)
    S = D @ D.T - gamma ** 2 * np.eye(p)
    Ah = A - B @ np.linalg.solve(R, D.T @ C)
    return np.block([[Ah, -gamma * (B @ np.linalg.solve(R, B.T))],
                     [gamma * (C.T @ np.linalg.solve(S, C)), -Ah.T]])


def imaginary_axis_frequencies(A, B, C, D, gamma: float, rtol: float = 1e-8) -> np.ndarray:
    """Frequencies (rad/s, >= 0, sorted) where some singular value of G(j w) equals gamma."""
    H = hamiltonian(A, B, C, D, gamma)
    return imaginary_eigen_frequencies(np.linalg.eigvals(H), max(1.0, np.linalg.norm(H, 1)), rtol)


def imaginary_eigen_frequencies(ev, hnorm: float, rtol: float = 1e-8) -> np.ndarray:
    """The imaginary-axis filter of a Hamiltonian's eigenvalues ``ev``: |Im| of those whose real
    part is within ``rtol`` of the spectrum's scale (plus 1e-12 of the Hamiltonian's 1-norm
    ``hnorm``), sorted and unique. Spurious candidates are harmless where only attained gains
    count (the bisection below); a missed one would not be."""
    imag = ev[np.abs(ev.real) <= rtol * max(1.0, np.abs(ev).max(initial=1.0)) + 1e-12 * hnorm]
    return np.unique(np.round(np.abs(imag.imag), 14))


def _refine(smax, w0, s0, delta=1e-3, steps=4):
    """Local maximisation of ``smax`` near ``w0`` by successive parabolas in log frequency
    (three gains per step, step ``delta`` shrinking with the move); returns the best
    ``(frequency, gain)`` seen, never worse than ``(w0, s0)``. A resonance peak is smooth,
    so a few steps reach the 1e-7 relative accuracy the Hamiltonian test then certifies."""
    best = (w0, s0)
    x, f0 = math.log(w0), s0
    for _ in range(steps):
        fm, fp = smax(math.exp(x - delta)), smax(math.exp(x + delta))
        for xx, ff in ((x - delta, fm), (x + delta, fp)):
            if ff > best[1]:
                best = (math.exp(xx), ff)
        curv = fp - 2.0 * f0 + fm
        if curv >= 0.0:           # not locally concave: no peak to home in on
            break
        step = 0.5 * delta * (fm - fp) / curv
        step = max(-4.0 * delta, min(4.0 * delta, step))
        x += step
        f0 = smax(math.exp(x))
        if f0 > best[1]:
            best = (math.exp(x), f0)
        delta = max(abs(step), 1e-7)
        if abs(step) < 1e-8:
            break
    return best


def _bbbs(A, B, C, D, tol, max_iter=60, hints=(), eig=None):
    """Return (gamma_lower, omega_peak, gamma_upper, iterations) for a stable continuous system.

    ``hints``: frequencies (rad/s) where the peak is expected (e.g. the previous iterate's peak
    in an optimisation). Each is refined by :func:`_refine` (parabolas in log frequency) before
    the first Hamiltonian test, so a good hint certifies in one eigenvalue problem; hints only raise the
    lower bound, so a wrong one costs time, never accuracy. ``eig``: ``(lam, V)`` of A if known.
    """
    lam, V = np.linalg.eig(A) if eig is None else eig
    smax = _sigma_max(A, B, C, D, lam, V)
    lower, wpeak = _first_peak(smax, lam, hints)
    if lower <= 0.0:
        return 0.0, math.inf, 0.0, 0
    hnorm = None
    it = 0
    while it < max_iter:
        it += 1
        gamma = (1.0 + 2.0 * tol) * lower
        H = hamiltonian(A, B, C, D, gamma)
        if hnorm is None:
            hnorm = max(1.0, np.linalg.norm(H, 1))
        ws = imaginary_eigen_frequencies(np.linalg.eigvals(H), hnorm)
        if ws.size == 0:
            return lower, wpeak, gamma, it
        if ws.size >= 2:
            a, b = ws[:-1], ws[1:]
            pts = list(np.where(a > 0, np.sqrt(a * b), 0.5 * (a + b)))
        else:
            pts = [0.5 * ws[0], 2.0 * ws[0]]
        best, wbest = lower, wpeak
        for w in pts:
            s = smax(float(w))
            if s > best:
                best, wbest = s, float(w)
        if best <= gamma:
            # No gain above gamma was found where the Hamiltonian pointed: the crossings were
            # numerical artefacts of a flat peak, and gamma is the certified bound.
            return lower, wpeak, gamma, it
        lower, wpeak = best, wbest
    raise SolverError(f"H-infinity bisection did not converge in {max_iter} iterations (lower bound {lower!r})")


def _sigma_max(A, B, C, D, lam, V):
    """``smax(w)``: the largest singular value of ``G(jw) = C (jwI - A)^-1 B + D`` (w in rad/s, inf allowed).

    A : (n, n) with eigenvalues ``lam`` (n,) and eigenvectors ``V`` (n, n); B : (n, m), C : (p, n), D : (p, m).
    """
    # Modal form makes each frequency evaluation O(p n m) instead of O(n^3); it is used only
    # when the eigenvector basis is well conditioned, else every evaluation solves with A.
    modal = None
    if np.linalg.cond(V) < 1e8:
        modal = (C @ V, np.linalg.solve(V, B.astype(complex)))

    def smax(w):
        if np.isinf(w):
            return float(np.linalg.norm(D, 2)) if D.size else 0.0
        if modal is None:
            G = freq_response(A, B, C, D, 1j * w)
        else:
            G = (modal[0] / (1j * w - lam)[None, :]) @ modal[1] + D
        if G.shape[0] >= G.shape[1]:
            return float(np.sqrt(max(np.linalg.eigvalsh(G.conj().T @ G)[-1], 0.0)))
        return float(np.sqrt(max(np.linalg.eigvalsh(G @ G.conj().T)[-1], 0.0)))
    return smax


def _first_peak(smax, lam, hints):
    """``(lower bound, its frequency)`` from the start frequencies and the refined hints, rad/s."""
    # Starting frequencies: infinity, zero, and the pole frequencies most likely to carry the
    # peak (lightly damped poles first), as in Bruinsma & Steinbuch (1990).
    cands = [math.inf, 0.0]
    absl = np.abs(lam)
    ratio = np.where(absl > 0, np.abs(lam.imag) / np.maximum(absl, 1e-300) / np.maximum(-lam.real, 1e-300), 0)
    order = np.argsort(-ratio)
    for k in order[:8]:
        if lam[k].imag > 0 or (lam[k].imag == 0 and absl[k] > 0):
            cands.append(float(absl[k]))
    lower, wpeak = -1.0, math.inf
    for w in cands:
        s = smax(w)
        if s > lower:
            lower, wpeak = s, w
    for w in hints:
        if math.isfinite(w) and w > 0.0:
            w, s = _refine(smax, float(w), smax(float(w)))
            if s > lower:
                lower, wpeak = s, w
    return lower, wpeak


def _peak_vectors(A, B, C, D, point):
    G = freq_response(A, B, C, D, point)
    U, s, Vh = np.linalg.svd(G)
    return U[:, 0], Vh[0].conj()


def hinf_norm_with_peak(A, B, C, D, *, method: str = "bbbs", tol: float = 1e-9,
                        dt: float | None = None, vectors: bool = True, hints=()) -> HinfPeak:
    """H-infinity norm with the peak frequency and the singular vectors there.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    C : ndarray, shape (p, n)
    D : ndarray, shape (p, m)
    method : {"bbbs", "slycot"}
    tol : float
        Relative accuracy.
    dt : float, optional
        Sample period (s) of a discrete-time system; None for continuous time.
    vectors : bool
        Compute the singular vectors at the peak (for gradients).
    hints : sequence of float
        Frequencies (rad/s) where the peak is expected, e.g. the peaks of the previous iterate
        of an optimisation (``bbbs`` only): they speed the search up and cannot make it less
        accurate (they only raise the lower bound that the Hamiltonian test certifies).

    Returns
    -------
    HinfPeak
        ``gamma = inf`` (with an :class:`UnstableLoopWarning`) if the system is not stable.
    """
    if method not in METHODS:
        raise ParameterError("method", method, f"unknown H-infinity method (choose from {', '.join(METHODS)})")
    A, B, C, D = _as_system(A, B, C, D)
    eig = None
    if method == "bbbs" and dt is None:
        eig = np.linalg.eig(A)      # reused by _bbbs: one eigendecomposition for both
        stable = is_stable(A, eigenvalues=eig[0])
    else:
        stable = is_stable(A, dt)
    if not stable:
        warnings.warn("closed loop is not asymptotically stable: H-infinity norm is inf",
                      UnstableLoopWarning, stacklevel=2)
        return HinfPeak(math.inf, math.nan, complex(math.nan), np.zeros(C.shape[0]), np.zeros(B.shape[1]),
                        math.inf, 0)
    if method == "slycot":
        gamma, w = _slycot(A, B, C, D, tol, dt)
        upper, it = gamma * (1 + tol), 0
        if dt is not None:
            w = w / dt
    elif dt is None:
        gamma, w, upper, it = _bbbs(A, B, C, D, tol, hints=hints, eig=eig)
    else:
        Ac, Bc, Cc, Dc = bilinear_to_continuous(A, B, C, D)
        # z = e^{j w dt} <-> s = j tan(w dt / 2)
        hc = [math.tan(0.5 * h * dt) for h in hints if math.isfinite(h) and 0.0 < h * dt < math.pi]
        gamma, wc, upper, it = _bbbs(Ac, Bc, Cc, Dc, tol, hints=hc)
        w = math.pi / dt if np.isinf(wc) else 2.0 * math.atan(wc) / dt
    if dt is None:
        point = complex(math.inf) if np.isinf(w) else 1j * w
    else:
        point = np.exp(1j * w * dt)
    u = v = None
    if vectors:
        u, v = _peak_vectors(A, B, C, D, point)
    return HinfPeak(float(gamma), float(w), point, u, v, float(upper), it)


def _slycot(A, B, C, D, tol, dt):
    import slycot  # slycot: optional (the second H-inf method); loaded when asked for
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    try:
        g, f = slycot.ab13dd("C" if dt is None else "D", "I", "N", "D", n, m, p,
                             A, np.eye(n), B, C, D, tol=tol)
    except Exception as e:  # slycot raises its own arithmetic errors
        raise SolverError(f"slycot AB13DD failed: {e}") from None
    return float(g), float(f)


def hinf_norm(A, B, C, D, *, method: str = "bbbs", tol: float = 1e-9, dt: float | None = None) -> float:
    """H-infinity norm ``sup_w sigma_max(C (j w I - A)^-1 B + D)`` of a stable system.

    See :func:`hinf_norm_with_peak` for the parameters. Returns inf (and warns
    :class:`UnstableLoopWarning`) if A is not stable.
    """
    return hinf_norm_with_peak(A, B, C, D, method=method, tol=tol, dt=dt, vectors=False).gamma


def closed_loop_norm(plant, K, *, method: str = "bbbs", tol: float = 1e-9) -> float:
    """``||T_zw(K)||_inf`` of ``plant`` (a :class:`synthesis.plant.RegulatorPlant`) under u = K x."""
    A, B, C, D = plant.closed_loop(K)
    return hinf_norm(A, B, C, D, method=method, tol=tol)
