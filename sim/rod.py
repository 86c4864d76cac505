"""The arm as a geometrically exact Cosserat rod (PyElastica), behind the plant protocol.

:class:`CosseratPlant` is the soft arm without the linear model's small-deflection, weightless
assumptions: a planar, clamped-free Cosserat rod (bending, shear, stretch) with Table I's
material, integrated by PyElastica's position Verlet. It offers the protocol of
:mod:`sim.stepper`, so the simulator node, ``python -m sim simulate`` and the offline replay use
it as they use the linear beam. docs/NONLINEAR.md has the model, the resolution study and the
validation.

Mapping to the segmented arm (so both plants see the same thing at small amplitude):

* state: w_i, w_t,i = lab-frame y displacement and velocity of the material point s_i = i L / N
  (linear interpolation between the two rod nodes around it);
* input: u_i (m/s^2) is a lab-frame y force u_i m_i, m_i = rho A_c h (h/2 for the tip: the linear
  model's lumped mass of node i), spread over node i's share of the rod, s in ((i - 1/2) h,
  (i + 1/2) h] (the tip: ((N - 1/2) h, L]), in proportion to the rod nodes' masses; the kick
  likewise adds a velocity to the rod nodes of that share;
* the clamp: PyElastica holds the first element (its root node and its directors), which makes
  the rod ~dl/2 shorter in effect (omega_1 about +0.9 dl / L); the rod therefore starts
  ``clamp_offset`` elements behind s = 0 (default 1/2), measured in the resolution study;
* the internal step: the period is cut into the fewest equal steps below ``margin`` x the
  stability bound: the fastest axial/shear wave over one element dl / sqrt(max(E, G) / rho), the
  shear-rotation oscillation of an element 2 / sqrt(alpha G A / (rho I)), and with Kelvin-Voigt
  damping the explicit internal-damping couple's dl^2 rho / (2 tau E) (recorded in ``record()``).

numba compiles PyElastica's kernels at the first start (~80 s cold on two loaded cores); they are cached in
``$SOFTARM_NUMBA_CACHE`` (default ``~/.cache/softarm/numba``, shared by every run).
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from common.errors import ParameterError
from sim.params import ModelSpec
from sim.environment import ENVIRONMENTS, INITIAL_CONDITIONS, Environment
from sim.stepper import check_switch

__all__ = ["CosseratPlant", "numba_cache_dir", "DEFAULT_ELEMENTS_PER_SEGMENT", "DEFAULT_MARGIN",
           "elastica_tip_load", "elastica_max_tip", "warm_up", "cache_files"]

#: Elements per segment (the resolution study of docs/NONLINEAR.md), capped below by MIN_ELEMENTS.
DEFAULT_ELEMENTS_PER_SEGMENT = 4
MIN_ELEMENTS = 80
#: Internal time step as a fraction of the stability bound dl / c.
DEFAULT_MARGIN = 0.5
#: The rod's extent behind the clamp point s = 0, in elements (the clamp holds the first element).
DEFAULT_CLAMP_OFFSET = 0.5


def numba_cache_dir() -> Path:
    """The persistent numba cache of the rod's kernels (``SOFTARM_NUMBA_CACHE`` or ~/.cache/softarm/numba)."""
    d = os.environ.get("SOFTARM_NUMBA_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "softarm", "numba")
    return Path(d)


def _import_elastica():
    if "numba" not in sys.modules:
        os.environ.setdefault("NUMBA_CACHE_DIR", str(numba_cache_dir()))
    os.makedirs(os.environ.get("NUMBA_CACHE_DIR", str(numba_cache_dir())), exist_ok=True)
    import elastica  # elastica: numba and its compile cache, loaded for a rod run only
    return elastica


def _cache_is_warm() -> bool:
    d = Path(os.environ.get("NUMBA_CACHE_DIR") or numba_cache_dir())
    return d.is_dir() and any(d.rglob("*.nbi"))


_ANNOUNCED = []


def _announce_compile() -> None:
    """One line on stderr, once per process and before numba loads anything, when the kernel cache
    is cold: the plant's build and first step then compile for up to ~80 s, and a start must not
    look hung."""
    if _ANNOUNCED:
        return
    _ANNOUNCED.append(True)
    if not _cache_is_warm():
        d = os.environ.get("NUMBA_CACHE_DIR") or numba_cache_dir()
        print(f"compiling the Cosserat rod's numba kernels (first start: up to ~80 s on two loaded cores for the "
              f"build and the first step; cached in {d} for every later run)", file=sys.stderr, flush=True)


#: The tip angle's closest approach to pi/2 in :func:`elastica_tip_load` (rad): the tip force grows
#: without bound as |w(L)| -> L; this gap keeps the elliptic parameter representable in double
#: precision and bounds the tip deflection computed at ``elastica_max_tip`` (0.961 L).
ELASTICA_TIP_ANGLE_GAP = 1e-6


def _elastica_parts(th_l: float):
    """1 - m and phi_1 of the tip-force elastica with tip angle th_l (m = (1 + sin th_l) / 2)."""
    sin = math.sin(th_l)
    return math.cos(th_l) ** 2 / (2.0 * (1.0 + sin)), math.asin(min(1.0, 1.0 / math.sqrt(1.0 + sin)))


def _elastica_quad(kind: str, phi1: float, m1: float) -> float:
    """int_phi1^(pi/2) of 1 / sqrt(1 - m sin^2) (``"F"``) or (2 m sin^2 - 1) / sqrt(1 - m sin^2) (``"Y"``).

    Written with cos^2 + (1 - m) sin^2 for 1 - m sin^2, so that m near 1 loses nothing; by
    quadrature rather than as differences of elliptic integrals, which cancel at small deflection."""
    import scipy.integrate  # scipy: sim.rod stays numpy-only at import

    def f(p):
        c2, s2 = math.cos(p) ** 2, math.sin(p) ** 2
        r = math.sqrt(c2 + m1 * s2)
        return 1.0 / r if kind == "F" else (s2 - c2 - 2.0 * m1 * s2) / r        # 2 m sin^2 - 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.integrate.IntegrationWarning)   # round-off at 1e-12 near the gap
        return scipy.integrate.quad(f, phi1, 0.5 * math.pi, epsabs=0.0, epsrel=1e-12, limit=400)[0]


def _elastica_tip_ratio(th_l: float) -> float:
    """|w(L)| / L of the tip-force elastica with tip angle th_l (increasing in th_l)."""
    m1, phi1 = _elastica_parts(th_l)
    return _elastica_quad("Y", phi1, m1) / _elastica_quad("F", phi1, m1)


_MAX_TIP = []


def elastica_max_tip(L: float) -> float:
    """The largest tip deflection, m, :func:`elastica_tip_load` computes (0.961 L; see ``ELASTICA_TIP_ANGLE_GAP``)."""
    if not _MAX_TIP:
        _MAX_TIP.append(_elastica_tip_ratio(0.5 * math.pi - ELASTICA_TIP_ANGLE_GAP))
    return _MAX_TIP[0] * L


def elastica_tip_load(L: float, EI: float, tip: float, n: int = 2001):
    """The exact inextensible elastica of a cantilever under a transverse tip force.

    theta'' = -(F / EI) cos(theta), theta(0) = 0, theta'(L) = 0 (a force F along +y at the tip,
    the rod along +x at the root; the force keeps its direction); F is found so that the tip
    deflection y(L) = ``tip``. In closed form (the first integral theta'^2 = 2 (F / EI)
    (sin theta_L - sin theta), 1 + sin theta = 2 m sin^2 phi, m = (1 + sin theta_L) / 2,
    sin phi_1 = 1 / sqrt(2 m)): sqrt(F / EI) L = int_phi1^(pi/2) dphi / sqrt(1 - m sin^2 phi),
    y(L) / L = int (2 m sin^2 phi - 1) / sqrt(1 - m sin^2 phi) dphi / (sqrt(F / EI) L), solved for
    the tip angle theta_L (y(L) grows with it); along the rod, with u = F(phi_1 | m) + sqrt(F / EI) s,
    theta = arcsin(2 m sn^2(u) - 1), x = 2 sqrt(m) (cos phi_1 - cn(u)) / sqrt(F / EI),
    y = (u - F(phi_1) - 2 (E(am u) - E(phi_1))) / sqrt(F / EI). Every tip deflection up to
    :func:`elastica_max_tip` (0.961 L) is computed; more is refused (ParameterError).

    Returns
    -------
    s, x, y, theta : ndarray, shape (n,)
        Arc length, lab coordinates (m) and tangent angle (rad) along the rod.
    F : float
        Tip force, N.
    """
    import scipy.optimize  # scipy.optimize, scipy.special: the exact elastica only (not a rod run's start)
    import scipy.special

    if not abs(tip) < L:
        raise ParameterError("amplitude", tip, f"a clamped inextensible rod's tip deflection is < L = {L:g} m")
    if not abs(tip) < elastica_max_tip(L):
        top = math.floor(elastica_max_tip(L) / L * 1e3) / 1e3
        raise ParameterError("amplitude", tip, f"the tip-load elastica is computed up to |w(L)| = {top:.3f} L "
                             f"= {top * L:g} m (the tip force grows without bound as |w(L)| -> L)")
    sgn = 1.0 if tip >= 0 else -1.0
    a = abs(tip)
    s = np.linspace(0.0, L, n)
    if a == 0:
        return s, s.copy(), np.zeros(n), np.zeros(n), 0.0
    # y(L) <= L sin(theta_L) < L theta_L: the tip angle lies above a / L
    th_l = scipy.optimize.brentq(lambda t: _elastica_tip_ratio(t) - a / L, a / L,
                                 0.5 * math.pi - ELASTICA_TIP_ANGLE_GAP, xtol=1e-15, rtol=1e-15, maxiter=500)
    m1, phi1 = _elastica_parts(th_l)
    m = 1.0 - m1
    ra = _elastica_quad("F", phi1, m1) / L                 # sqrt(F / EI), 1/m
    u1 = scipy.special.ellipkinc(phi1, m)
    u = u1 + ra * s
    sn, cn, _dn, ph = scipy.special.ellipj(u, m)
    th = np.arcsin(np.clip(2.0 * m * sn ** 2 - 1.0, -1.0, 1.0))
    x = (2.0 * math.sqrt(m) / ra) * (math.cos(phi1) - cn)
    y = ((u - u1) - 2.0 * (scipy.special.ellipeinc(ph, m) - scipy.special.ellipeinc(phi1, m))) / ra
    return s, x, sgn * y, sgn * th, sgn * EI * ra ** 2


def paper_rod_angles(L: float, amplitude: float | None):
    """The clamped part of eq. (14) on the inextensible rod (docs/NONLINEAR.md): the projection g of
    sin(3 pi s / 2L) on the first four exact cantilever modes, scaled to tip deflection
    ``amplitude`` (default 1, the paper's; the sign of (14), tip at -amplitude), laid so that the
    material point s is displaced by amplitude g(s): tangent angle arcsin(amplitude g'(s)).
    Refused (ParameterError) where |amplitude g'| reaches 1.

    Returns
    -------
    s, theta : ndarray
        Arc-length grid (m) and tangent angle (rad).
    """
    from sim.modes import cantilever_mode, cantilever_roots  # sim.modes imports scipy: sim.rod stays numpy-only
    amp = 1.0 if amplitude is None else float(amplitude)
    xs = np.linspace(0.0, L, 8001)
    phi = cantilever_mode(cantilever_roots(4), xs, L)      # (4, len) exact cantilever modes
    f = np.sin(1.5 * np.pi * xs / L)
    coef = np.trapezoid(phi * f, xs, axis=1) / np.trapezoid(phi * phi, xs, axis=1)
    g = coef @ phi
    g = g / abs(g[-1])
    dg = np.gradient(g, xs)
    if np.max(np.abs(amp * dg)) >= 0.999:
        raise ParameterError("amplitude", amp, f"the rod cannot take the clamped part of eq. (14) at this "
                             f"amplitude (max slope {np.max(np.abs(amp * dg)):.2f} >= 1): at most "
                             f"{0.999 / np.max(np.abs(dg)):.3f} m")
    return xs, np.arcsin(amp * dg)


class CosseratPlant:
    """The planar clamped-free Cosserat rod of the arm (PyElastica), plant protocol.

    Parameters
    ----------
    spec : ModelSpec
        Material (E, rho, A_c, I, L, D), N and damping (``kelvin_voigt``: tau s, an internal
        couple tau EI d(kappa)/dt; ``modal``: zeta as a mass-proportional damper matched at the
        exact omega_1, ratio zeta omega_1 / omega_k at higher modes). ``bc`` is not used: the rod is
        clamped-free.
    dt : float
        Control period, s.
    initial_condition : {"paper", "tip-load", "zero"}
    amplitude : float, optional
        Tip deflection of the initial shape, m (``tip-load`` default 1 mm; ``paper`` default 1:
        refused, the rod cannot take it).
    environment : sim.environment.Environment
    elements_per_segment : int, optional
        Rod elements per segment (default: ``DEFAULT_ELEMENTS_PER_SEGMENT``, at least
        ``MIN_ELEMENTS`` in all).
    margin : float
        Internal step / stability bound (0, 1].
    shear_modulus : float, optional
        G, Pa (default E / 3, incompressible).
    clamp_offset : float
        Rod elements behind the clamp point (see the module text).
    """

    kind = "cosserat"

    def __init__(self, spec: ModelSpec, dt: float, *, initial_condition: str = "tip-load",
                 amplitude: float | None = None, environment=None, elements_per_segment: int | None = None,
                 margin: float = DEFAULT_MARGIN, shear_modulus: float | None = None,
                 clamp_offset: float = DEFAULT_CLAMP_OFFSET):
        self.spec = spec
        self.n = n = spec.n
        self.dt = float(dt)
        m, G = self._checked(dt, initial_condition, elements_per_segment, margin, shear_modulus)
        self.env = environment or Environment()
        self.m, self.margin, self.G, self.clamp_offset = int(m), float(margin), G, float(clamp_offset)
        self.initial_condition, self.amplitude = initial_condition, amplitude
        self._discretise()
        self._build_system()
        self._map_segments()
        self.u_held = np.zeros(n)
        #: A lab-frame y force on the tip node, N, held with the inputs (static checks; 0 in use).
        self.tip_force = 0.0
        self.first_step_s = None
        self._set_shape()
        self._saved = [np.array(a, copy=True) for a in self._state_arrays()]
        self.x0 = self._readout()
        self.x = self.x0.copy()

    # -- construction ------------------------------------------------------------------------
    def _checked(self, dt, initial_condition, elements_per_segment, margin, shear_modulus):
        """The arguments validated; returns ``(elements per segment, G in Pa)``."""
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ParameterError("dt", dt, "control period must be > 0 (s)")
        if initial_condition not in INITIAL_CONDITIONS:
            raise ParameterError("initial-condition", initial_condition,
                                 f"must be one of {', '.join(INITIAL_CONDITIONS)}")
        p = self.spec.params
        if elements_per_segment is None:
            elements_per_segment = max(DEFAULT_ELEMENTS_PER_SEGMENT, math.ceil(MIN_ELEMENTS / self.n))
        m = elements_per_segment
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise ParameterError("elements-per-segment", m, "must be an integer >= 1")
        if not (isinstance(margin, (int, float)) and 0 < margin <= 1):
            raise ParameterError("margin", margin, "must be in (0, 1]")
        G = p.E / 3.0 if shear_modulus is None else float(shear_modulus)
        if not (math.isfinite(G) and G > 0):
            raise ParameterError("shear-modulus", shear_modulus, "must be > 0 (Pa)")
        return m, G

    def _discretise(self):
        """The element grid (``s_nodes`` (n_elem + 1,), ``s_points`` (N,), m) and the internal step, s."""
        spec, p, G, n = self.spec, self.spec.params, self.G, self.n
        h = spec.h
        # m N elements of length dl, from s = -clamp_offset dl (behind the clamp point) to s = L.
        self.n_elem = self.m * n
        self.dl = dl = p.L / (self.n_elem - self.clamp_offset)
        s0 = -self.clamp_offset * dl
        self.s_nodes = s0 + dl * np.arange(self.n_elem + 1)       # reference arc length of each node
        self.s_points = h * np.arange(1, n + 1)
        # Stability of the explicit step: the fastest axial/shear wave over one element, and the
        # shear-rotation oscillation of an element (sqrt(alpha G A / (rho I)), alpha = 27/28 in
        # PyElastica), each with the Verlet limit omega dt < 2 (wave: dt < dl / c).
        c_wave = math.sqrt(max(p.E, G) / p.rho)
        w_rot = math.sqrt(27.0 / 28.0 * G * p.A_c / (p.rho * p.I))
        self.dt_bound = min(dl / c_wave, 2.0 / w_rot)
        if spec.damping > 0 and spec.damping_model == "kelvin_voigt":
            # the explicit internal-damping couple: tau omega_max^2 dt < 2, omega_max = 2 c / dl
            self.dt_bound = min(self.dt_bound, 2.0 / (spec.damping * (2.0 * math.sqrt(p.E / p.rho) / dl) ** 2))
        self.substeps = max(1, math.ceil(self.dt / (self.margin * self.dt_bound)))
        self.dt_internal = self.dt / self.substeps

    def _build_system(self):
        """The PyElastica rod, clamped, with its input buffer, loads and damping; sets ``sim``, ``rod``."""
        spec, p = self.spec, self.spec.params
        _announce_compile()
        ea = _import_elastica()
        BufferForce, EnvForce = _forcing_classes()
        rho_eff = p.rho + self.env.added_mass * self.env.fluid_density
        radius = math.sqrt(p.A_c / math.pi)

        class _Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
            pass

        sim = _Sim()
        s0, length = -self.clamp_offset * self.dl, self.n_elem * self.dl
        rod = ea.CosseratRod.straight_rod(
            self.n_elem, np.array([s0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
            length, radius, rho_eff, youngs_modulus=p.E, shear_modulus=self.G)
        # Table I's I (the printed value) instead of the circle's A^2 / (4 pi).
        i_circle = radius ** 4 * math.pi / 4
        rod.bend_matrix[0, 0, :] *= p.I / i_circle
        rod.bend_matrix[1, 1, :] *= p.I / i_circle
        self.node_mass = np.array(rod.mass)            # with the added mass
        self.dry_mass = self.node_mass * (p.rho / rho_eff)
        sim.append(rod)
        sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
        # The input: lab-frame forces through a buffer the forcing object holds.
        self._force = np.zeros((3, self.n_elem + 1))
        sim.add_forcing_to(rod).using(BufferForce, buffer=self._force)
        g = np.array([self.env.gravity[0], self.env.gravity[1], 0.0])
        self._weight = bool(np.any(g))
        self._kv = spec.damping if (spec.damping > 0 and spec.damping_model == "kelvin_voigt") else 0.0
        self._drag = 0.5 * self.env.fluid_density * self.env.drag * p.D if self.env.drag > 0 else 0.0
        if self._weight or self._kv or self._drag:
            sim.add_forcing_to(rod).using(EnvForce, plant=self, gravity=g)
        if spec.damping > 0 and spec.damping_model == "modal":
            from sim.modes import cantilever_frequencies  # sim.modes imports scipy: sim.rod stays numpy-only
            w1 = float(cantilever_frequencies(p, 1)[0])
            sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=2.0 * spec.damping * w1,
                                  time_step=self.dt_internal)
        sim.finalize()
        self.sim, self.rod = sim, rod
        self.stepper = ea.PositionVerlet()
        self.t = 0.0

    def _map_segments(self):
        """Which nodes carry each segment's input (``_input_map`` (N, n_elem + 1)) and where its point is read."""
        n, h, p, dl = self.n, self.spec.h, self.spec.params, self.dl
        # Which segment's share each node belongs to (0: none, near the root), and the interpolation.
        share = np.floor(self.s_nodes / h + 0.5).astype(int)
        share[self.s_nodes <= 0.5 * h + 1e-12 * h] = 0
        share = np.clip(share, 0, n)
        self._share = share
        lumped = p.rho * p.A_c * h * np.ones(n)
        lumped[-1] *= 0.5
        self._lumped = lumped
        # force on node j for u_i: u_i m_i * (node mass / share mass), dry masses (the actuator's force)
        w = np.zeros((n, self.n_elem + 1))
        for i in range(1, n + 1):
            sel = share == i
            w[i - 1, sel] = self.dry_mass[sel] / self.dry_mass[sel].sum() * lumped[i - 1]
        self._input_map = w                            # (N, nodes): y force per unit u
        self._kick_sel = [np.nonzero(share == i)[0] for i in range(1, n + 1)]
        j = np.searchsorted(self.s_nodes, self.s_points) - 1
        j = np.clip(j, 0, self.n_elem - 1)
        self._ij = j
        self._fr = (self.s_points - self.s_nodes[j]) / dl

    # -- the initial shape -------------------------------------------------------------------
    def _set_shape(self):
        p = self.spec.params
        kind, a = self.initial_condition, self.amplitude
        if kind == "zero":
            return
        if kind == "tip-load":
            a = 1e-3 if a is None else float(a)
            sg, _x, _y, th, _F = elastica_tip_load(p.L, p.E * p.I, a, n=8001)
        else:  # paper
            sg, th = self._paper_angles(a)
        self._lay(sg, th)

    def _paper_angles(self, a):
        return paper_rod_angles(self.spec.params.L, a)

    def _lay(self, sg, theta):
        """Lay the rod at rest along the tangent angle theta(s) (on the grid sg, s >= 0); the clamped
        first element stays straight, so the part behind s = 0 is the straight root."""
        import scipy.integrate  # scipy.integrate: the rod's initial shape only
        xg = scipy.integrate.cumulative_trapezoid(np.cos(theta), sg, initial=0.0)
        yg = scipy.integrate.cumulative_trapezoid(np.sin(theta), sg, initial=0.0)
        sn = self.s_nodes
        pos = self.rod.position_collection
        pos[0, :] = np.where(sn <= 0, sn, np.interp(np.clip(sn, 0, None), sg, xg))
        pos[1, :] = np.where(sn <= 0, 0.0, np.interp(np.clip(sn, 0, None), sg, yg))
        pos[1, :2] = 0.0                                    # the clamped element: along x
        d = np.diff(pos[:2], axis=1)
        ang = np.arctan2(d[1], d[0])
        ang[0] = 0.0
        c, s = np.cos(ang), np.sin(ang)
        D = self.rod.director_collection
        # d1 = z (the normal of the plane), d3 = the tangent (c, s, 0), d2 = d3 x d1 = (s, -c, 0)
        D[0, :, :] = 0.0
        D[0, 2, :] = 1.0
        D[1, 0, :], D[1, 1, :], D[1, 2, :] = s, -c, 0.0
        D[2, 0, :], D[2, 1, :], D[2, 2, :] = c, s, 0.0

    # -- the protocol ------------------------------------------------------------------------
    def _state_arrays(self):
        r = self.rod
        return (r.position_collection, r.velocity_collection, r.director_collection, r.omega_collection,
                r.acceleration_collection, r.alpha_collection)

    def _readout(self) -> np.ndarray:
        r = self.rod
        j, f = self._ij, self._fr
        y, v = r.position_collection[1], r.velocity_collection[1]
        w = (1 - f) * y[j] + f * y[j + 1]
        wt = (1 - f) * v[j] + f * v[j + 1]
        return np.concatenate([w, wt])

    def _advance(self, u, duration):
        nsub = max(1, int(round(duration / self.dt_internal)))
        h = duration / nsub
        self._force[1, :] = u @ self._input_map
        self._force[1, -1] += self.tip_force
        st, sim = self.stepper, self.sim
        t = self.t
        for _ in range(nsub):
            t = st.step(sim, t, h)
        self.t = float(t)

    def step(self, u, switch=None):
        """One control period with ``u`` (N,) held (from ``switch[i]`` on for segment i)."""
        u = np.asarray(u, dtype=float)
        s = check_switch(switch, self.n, self.dt)
        if self.first_step_s is None:
            t0 = time.perf_counter()
        if s is None:
            self._advance(u, self.dt)
        else:
            cuts = sorted({float(t) for t in s if 0.0 < t < self.dt})
            t0s = 0.0
            for t1 in cuts + [self.dt]:
                self._advance(np.where(s <= t0s, u, self.u_held), t1 - t0s)
                t0s = t1
        if self.first_step_s is None:
            self.first_step_s = time.perf_counter() - t0
        self.u_held = u
        self.x = self._readout()
        return self.x

    def reset(self):
        for a, b in zip(self._state_arrays(), self._saved):
            a[...] = b                                     # in place: the arrays are views of one block
        self.x = self._readout()

    def kick(self, segment: int, amplitude: float):
        self.rod.velocity_collection[1, self._kick_sel[segment - 1]] += amplitude
        self.x = self._readout()

    def out_of_plane(self) -> float:
        """Largest |z| of any node, m (planar motion: stays 0)."""
        return float(np.max(np.abs(self.rod.position_collection[2])))

    def record(self) -> dict:
        return {"kind": "cosserat", "elements": self.n_elem, "elements_per_segment": self.m,
                "element_length_m": self.dl, "clamp_offset": self.clamp_offset, "margin": self.margin,
                "dt": self.dt, "dt_internal": self.dt_internal, "substeps": self.substeps,
                "dt_stability_bound": self.dt_bound, "shear_modulus": self.G,
                "initial_condition": self.initial_condition, "amplitude": self.amplitude,
                "environment": self.env.to_dict(),
                "damping": {"value": self.spec.damping, "model": self.spec.damping_model},
                "integrator": "elastica.PositionVerlet", "elastica_version": _version()}


def _version() -> str:
    try:
        from importlib.metadata import version   # ~70 ms of imports: only the record's version field needs it
        return version("pyelastica")
    except Exception:  # noqa: BLE001
        return "unknown"


_CLASSES = []


def _forcing_classes():
    if _CLASSES:
        return _CLASSES
    ea = _import_elastica()

    class BufferForce(ea.NoForces):
        """Adds the plant's force buffer (lab frame, (3, nodes), N) to the rod's external forces."""

        def __init__(self, buffer):
            super().__init__()
            self.buffer = buffer

        def apply_forces(self, system, time=0.0):
            system.external_forces[...] += self.buffer

    class Environment(ea.NoForces):
        """Weight less buoyancy, Morison drag and the Kelvin-Voigt couple (docs/NONLINEAR.md)."""

        def __init__(self, plant, gravity):
            super().__init__()
            self.plant = plant
            p = plant.spec.params
            rho_f = plant.env.fluid_density
            # (rho - rho_f) A per length times g, on the dry node masses
            self.weight = np.outer(gravity, plant.dry_mass * (1.0 - rho_f / p.rho)) if np.any(gravity) else None
            self.kv = plant._kv * p.E * p.I
            self.drag = plant._drag
            lengths = np.full(plant.n_elem + 1, plant.dl)
            lengths[0] = lengths[-1] = 0.5 * plant.dl
            self.lengths = lengths

        def apply_forces(self, system, time=0.0):
            if self.weight is not None:
                system.external_forces[...] += self.weight
            if self.drag:
                v = system.velocity_collection
                t = system.tangents
                tn = np.zeros_like(v)
                tn[:, :-1] += t
                tn[:, 1:] += t
                tn /= np.linalg.norm(tn, axis=0)
                vn = v - np.sum(v * tn, axis=0) * tn
                system.external_forces[...] -= self.drag * self.lengths * np.linalg.norm(vn, axis=0) * vn

        def apply_torques(self, system, time=0.0):
            if self.kv:
                om = system.omega_collection[0]
                c = self.kv * np.diff(om) / system.rest_voronoi_lengths
                tq = np.zeros_like(om)
                tq[:-1] += c
                tq[1:] -= c
                system.external_torques[0] += tq

    _CLASSES[:] = [BufferForce, Environment]
    return _CLASSES


def warm_up() -> float:
    """Compile (or load from the cache) the rod's kernels on small rods; returns the wall time, s.

    Two rods of 20 elements take one control period each: a bare one (vacuum, no damping) and one
    in water with modal damping (``AnalyticalLinearDamper``), so that every kernel a plant of any
    size, environment or damping uses is in the persistent cache afterwards (numba's cache is keyed
    by the argument types, not the array sizes).
    """
    t0 = time.perf_counter()
    CosseratPlant(ModelSpec(n=4), 0.01, initial_condition="zero", elements_per_segment=5).step(np.zeros(4))
    CosseratPlant(ModelSpec(n=4, damping=0.1, damping_model="modal"), 0.01, initial_condition="tip-load",
                  environment=ENVIRONMENTS["water"], elements_per_segment=5).step(np.zeros(4))
    return time.perf_counter() - t0


def cache_files() -> int:
    """Number of numba index files (one per cached kernel) in the rod's cache directory."""
    d = Path(os.environ.get("NUMBA_CACHE_DIR") or numba_cache_dir())
    return sum(1 for _ in d.rglob("*.nbi")) if d.is_dir() else 0
