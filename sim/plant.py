"""The plants behind the simulator: the linear exact-ZOH beam and the Cosserat rod, one protocol.

The protocol (``n``, ``dt``, ``x0``, ``x``, ``step(u, switch=None)``, ``reset()``,
``kick(segment, amplitude)``, ``record()``) is documented in :mod:`sim.stepper`, which the
simulator's protocol in ``arm/`` uses without scipy. This module builds plants:

* :class:`LinearPlant`: the semi-discrete beam of :mod:`sim.beam`, exact zero-order hold at the
  control period (``Ad x + Bd u``, bit for bit what the simulator did before the protocol); with
  switch times, the period is cut at the sorted distinct switch times and each sub-interval is the
  exact ZOH of its length (matrices cached per length), so the result is exact for the linear
  plant whatever the times; with a switch grid (:meth:`LinearPlant.prepare_switch_grid`, the
  actuator's sampling period h) switch times on the grid take one gather and one matrix-vector
  product from a precomputed table instead (exact too);
* :func:`make_plant`: ``"linear"`` or ``"cosserat"`` (:class:`sim.rod.CosseratPlant`, PyElastica)
  from a :class:`sim.params.ModelSpec`, the control period, the initial state and the
  :class:`sim.environment.Environment`; :func:`plant_from_record` rebuilds the plant of a run (``run.npz``
  ``plant``) for the offline replay;
* the initial shapes both plants can take (:func:`initial_state`: ``paper`` | ``tip-load`` |
  ``zero``, amplitude = tip deflection, m).

Environment (rod only; the linear model is the paper's weightless arm in vacuum): gravity
(lab frame, in the plane), a fluid's density (buoyancy and added mass) and Morison drag; the
formulas are in docs/NONLINEAR.md.
"""

from __future__ import annotations

import json
import math

import numpy as np

from common.errors import ParameterError
from sim.beam import state_space
from sim.params import ModelSpec
from sim.environment import INITIAL_CONDITIONS, PLANTS, Environment
from sim.params import W_MAX
from sim.rod import CosseratPlant, elastica_max_tip, elastica_tip_load, paper_rod_angles
from sim.stepper import MatrixPlant, check_switch

#: Largest number of switch offsets per period a switch grid may hold (the table is (M+1, N, 2N)
#: doubles: 10 001 x 40 x 80 x 8 B = 256 MB at N = 40).
MAX_SWITCH_GRID = 10_000
#: Tolerance within which a switch time counts as on the grid, s.
GRID_TOL_S = 1e-12

__all__ = ["LinearPlant", "make_plant", "plant_from_record", "initial_state", "check_plant_options", "closed_loop",
           "linear_tip_load_shape"]

class LinearPlant(MatrixPlant):
    """The linear beam (:mod:`sim.beam`) with the exact zero-order hold, switch times included.

    A :class:`sim.stepper.MatrixPlant` whose matrices come from the model (its ``reset``, ``kick``
    are that plant's), which can also discretise the sub-intervals of a period.

    Parameters
    ----------
    spec : ModelSpec
    dt : float
        Control period, s.
    x0 : ndarray, shape (2N,)
        Initial state [w (m); w_dot (m/s)].
    """

    kind = "linear"

    def __init__(self, spec: ModelSpec, dt: float, x0):
        from sim.simulate import zoh  # sim.simulate imports scipy: sim.plant stays numpy-only
        self.spec = spec
        n = spec.n
        x0 = np.array(x0, dtype=float)
        if x0.shape != (2 * n,):
            raise ParameterError("x0", x0.shape, f"initial state must have shape ({2 * n},)")
        self.A, self.B, _, _ = state_space(spec)
        super().__init__(*zoh(self.A, self.B, float(dt)), x0, float(dt))
        self._sub = {}

    def _zoh(self, length: float):
        key = round(length * 1e12)
        m = self._sub.get(key)
        if m is None:
            from sim.simulate import zoh  # sim.simulate imports scipy: sim.plant stays numpy-only
            m = self._sub[key] = zoh(self.A, self.B, length)
        return m

    def prepare_switch_grid(self, h: float) -> None:
        """Precompute the exact step for switch times on the grid {0, h, 2h, ..., M h} (and dt).

        Segment i holds its previous command ``u_held[i]`` over [0, s_i) and ``u[i]`` over
        [s_i, dt), so (variation of constants, per input column)::

            x+ = Ad x + Bd u + sum_i G(s_i)[:, i] (u_held[i] - u[i]),
            G(s) = expm(A (dt - s)) Bd(s),   Bd(s) = int_0^s expm(A sigma) dsigma B,

        G(0) = 0 (all new), G(dt) = Bd (all held). The table holds G(j h) for j = 0..M,
        M = floor(dt / h) (and G(dt) when dt is not a multiple of h); :meth:`step` uses it when
        every switch time is within 1e-12 s of a grid point, the cut method otherwise.

        Parameters
        ----------
        h : float
            The actuator's sampling period, s, in (0, dt]; at most ``MAX_SWITCH_GRID`` offsets
            per period.

        Raises
        ------
        ParameterError
            ``actuator_period_s`` not in (0, dt], or too fine for the table.
        """
        given = h
        h = float(h) if isinstance(h, (int, float)) and not isinstance(h, bool) else math.nan
        if not (math.isfinite(h) and 0.0 < h <= self.dt):
            raise ParameterError("actuator_period_s", given, f"must be in (0, dt = {self.dt:g}] s")
        m = int(math.floor(self.dt / h + 1e-9))
        if m > MAX_SWITCH_GRID:
            raise ParameterError("actuator_period_s", h, f"gives {m} switch offsets per period of {self.dt:g} s "
                                 f"(at most {MAX_SWITCH_GRID}): the table would not fit; use a coarser period")
        offs = [j * h for j in range(m + 1)]
        if abs(offs[-1] - self.dt) <= GRID_TOL_S:
            offs[-1] = self.dt
        else:
            offs.append(self.dt)
        n = self.n
        G = np.empty((len(offs), n, 2 * n))
        for j, s in enumerate(offs):
            if s == 0.0:
                G[j] = 0.0
            elif s == self.dt:
                G[j] = self.Bd.T
            else:
                G[j] = (self._zoh(self.dt - s)[0] @ self._zoh(s)[1]).T
        self.switch_h = h
        self._grid_s = np.array(offs)
        self._grid_G = G                  # (L, N, 2N): row i of G[j] is column i of G(s_j)
        self._grid_rows = G.reshape(len(offs) * n, 2 * n)   # row j N + i: G[j][i], for one gather
        self._grid_extra = len(offs) == m + 2                # dt is not a multiple of h: G(dt) last
        self._cols = np.arange(n)

    def _grid_index(self, s):
        """Indices into the switch table of the times ``s`` (N,), or None when one is off the grid."""
        g = getattr(self, "_grid_s", None)
        if g is None:
            return None
        j = (s * (1.0 / self.switch_h) + 0.5).astype(np.intp)      # s >= 0: the nearest grid index
        np.minimum(j, len(g) - 1, out=j)
        if self._grid_extra:
            j[np.abs(s - self.dt) <= GRID_TOL_S] = len(g) - 1
        if np.abs(g[j] - s).max() <= GRID_TOL_S:
            return j
        return None

    def step(self, u, switch=None):
        """One control period with ``u`` (N,) held (from ``switch[i]`` on for segment i)."""
        u = np.asarray(u, dtype=float)
        s = check_switch(switch, self.n, self.dt)
        if s is None:
            self.x = self.Ad @ self.x + self.Bd @ u
        else:
            j = self._grid_index(s)
            if j is not None:
                # The table (prepare_switch_grid): one gather, one matrix-vector product.
                # (G[0] = 0: a segment switching at 0 adds nothing.)
                rows = self._grid_rows.take(j * self.n + self._cols, axis=0)
                self.x = self.Ad @ self.x + self.Bd @ u + (self.u_held - u) @ rows
            else:
                self.x = self._cut(u, s)
        self.u_held = u
        return self.x

    def _cut(self, u, s):
        """The period cut at the distinct switch times; on each piece the input is constant."""
        cuts = sorted({float(t) for t in s if 0.0 < t < self.dt})
        x, t0 = self.x, 0.0
        for t1 in cuts + [self.dt]:
            cur = np.where(s <= t0, u, self.u_held)
            Ad, Bd = self._zoh(t1 - t0)
            x = Ad @ x + Bd @ cur
            t0 = t1
        return x

    def record(self) -> dict:
        r = {"kind": "linear", "discretisation": "exact ZOH", "dt": self.dt}
        h = getattr(self, "switch_h", None)
        if h is not None:
            r["actuator_period_s"] = h
        return r


def linear_tip_load_shape(spec: ModelSpec) -> np.ndarray:
    """The linear model's static deflection under a tip force, normalised to w_N = 1 (N,).

    Solves ``(b^2 / h^4) A_h w = e_N`` (the static balance of eq. (6) with the load on node N)
    for the model's own stencil; for ``bc=clamped`` this is the cubic x^2 (3L - x) / (2 L^3) at
    the nodes (the exact static cantilever, to round-off).
    """
    A, _, _, _ = state_space(spec)
    n = spec.n
    stiff = -A[n:, :n]
    e = np.zeros(n)
    e[-1] = 1.0
    w = np.linalg.solve(stiff, e)
    return w / w[-1]


def initial_state(spec: ModelSpec, kind: str = "paper", amplitude: float | None = None) -> np.ndarray:
    """Initial state (2N,) of the linear model, zero velocity.

    ``paper``: eq. (14) times ``amplitude`` (default 1: the paper's, tip deflection -1 m);
    ``tip-load``: the static shape under a tip force with tip deflection ``amplitude`` m (default
    1 mm); ``zero``: at rest.
    """
    from sim.simulate import paper_initial_condition  # sim.simulate imports scipy: sim.plant stays numpy-only
    if kind not in INITIAL_CONDITIONS:
        raise ParameterError("initial-condition", kind, f"must be one of {', '.join(INITIAL_CONDITIONS)}")
    if amplitude is not None and (not math.isfinite(amplitude)):
        raise ParameterError("amplitude", amplitude, "must be a finite tip deflection, m")
    n = spec.n
    if kind == "paper":
        x = paper_initial_condition(spec)
        return x if amplitude is None else x * float(amplitude)
    if kind == "zero":
        return np.zeros(2 * n)
    a = 1e-3 if amplitude is None else float(amplitude)
    return np.concatenate([a * linear_tip_load_shape(spec), np.zeros(n)])


def check_plant_options(kind: str, spec: ModelSpec, initial_condition: str, amplitude, environment=None,
                        rod=None) -> None:
    """The cheap checks of :func:`make_plant` (no rod built): a bad option is a ParameterError naming it."""
    env = environment or Environment()
    if kind not in PLANTS:
        raise ParameterError("plant", kind, f"must be one of {', '.join(PLANTS)}")
    if initial_condition not in INITIAL_CONDITIONS:
        raise ParameterError("initial-condition", initial_condition,
                             f"must be one of {', '.join(INITIAL_CONDITIONS)}")
    if kind == "linear":
        if not env.is_vacuum:
            raise ParameterError("plant", kind, "gravity and a fluid act on the Cosserat rod only (the linear "
                                 "model is the paper's weightless arm): use --plant cosserat")
        if rod:
            raise ParameterError("plant", kind, "rod options (elements per segment, shear modulus) need --plant "
                                 "cosserat")
        return
    if initial_condition == "paper":
        paper_rod_angles(spec.params.L, amplitude)
    elif (initial_condition == "tip-load" and amplitude is not None
          and not abs(amplitude) < elastica_max_tip(spec.params.L)):
        elastica_tip_load(spec.params.L, 1.0, amplitude, n=2)      # raises the ParameterError that says why
    m = (rod or {}).get("elements_per_segment")
    if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
        raise ParameterError("elements-per-segment", m, "must be an integer >= 1")
    G = (rod or {}).get("shear_modulus")
    if G is not None and (isinstance(G, bool) or not isinstance(G, (int, float)) or not (math.isfinite(G) and G > 0)):
        raise ParameterError("shear-modulus", G, "the rod's shear modulus must be a finite number > 0 (Pa)")


def make_plant(kind: str, spec: ModelSpec, dt: float, *, initial_condition: str = "paper",
               amplitude: float | None = None, x0=None, environment: Environment | None = None,
               rod: dict | None = None):
    """The plant ``kind`` (``linear`` | ``cosserat``) of the model ``spec`` at control period dt.

    Parameters
    ----------
    kind : {"linear", "cosserat"}
    spec : ModelSpec
        The arm (material, N, damping). ``spec.bc`` names the linear stencil; the rod is always
        clamped-free.
    dt : float
        Control period, s.
    initial_condition, amplitude
        See :func:`initial_state` (the rod: :meth:`sim.rod.CosseratPlant.shape_state`).
    x0 : ndarray, shape (2N,), optional
        An explicit initial state (the linear plant only).
    environment : Environment, optional
        The rod's surroundings (the linear plant refuses anything but vacuum).
    rod : dict, optional
        Keyword options of :class:`sim.rod.CosseratPlant` (``elements_per_segment``, ``margin``,
        ``shear_modulus``).
    """
    env = environment or Environment()
    check_plant_options(kind, spec, initial_condition, amplitude, env, rod)
    if kind == "linear":
        if x0 is None:
            x0 = initial_state(spec, initial_condition, amplitude)
        return LinearPlant(spec, dt, x0)
    if x0 is not None:
        raise ParameterError("x0", "given", "the rod starts from a named shape (--initial-condition), not a "
                             "state vector")
    return CosseratPlant(spec, dt, initial_condition=initial_condition, amplitude=amplitude, environment=env,
                         **(rod or {}))


def plant_from_record(record, spec: ModelSpec, dt: float, x0=None):
    """The plant a run used, from its ``run.npz`` ``plant`` record (JSON text or dict)."""
    r = json.loads(str(record)) if not isinstance(record, dict) else record
    kind = r.get("kind", "linear")
    if kind == "linear":
        p = LinearPlant(spec, dt, x0)
        if r.get("actuator_period_s") is not None:
            p.prepare_switch_grid(float(r["actuator_period_s"]))
        return p
    env = Environment(**{k: (tuple(v) if k == "gravity" else v) for k, v in r["environment"].items()})
    return make_plant("cosserat", spec, dt, initial_condition=r["initial_condition"], amplitude=r["amplitude"],
                      environment=env, rod={"elements_per_segment": r["elements_per_segment"],
                                            "margin": r["margin"], "shear_modulus": r["shear_modulus"]})


def closed_loop(plant, K=None, steps: int = 1, w_max: float | None = None, rows_gain=None,
                u_max: float = math.inf):
    """Run ``plant`` under the sampled feedback u_k = K x_k (open loop if K is None).

    Parameters
    ----------
    plant : a plant (protocol of :mod:`sim.stepper`)
    K : ndarray, shape (N, 2N), optional
    steps : int
        Control periods to run.
    w_max : float, optional
        Divergence bound, m (default ``sim.params.W_MAX``): the run stops after the first step
        at which some |w_i| exceeds it (or is not finite).
    rows_gain : callable, optional
        k -> the gain of step k (overrides K; the offline replay of a run with fallback rows).
    u_max : float
        Actuator limit, m/s^2: u_k = clip(K x_k, -u_max, u_max), as the segments saturate (default inf:
        none).

    Returns
    -------
    X : ndarray, shape (K'+1, 2N)
        States at t_0 .. t_K' (K' = steps, or the step at which the run diverged).
    U : ndarray, shape (K'+1, N)
        u_k applied over [t_k, t_k+1) (the last row: K x_K', as :class:`sim.simulate.Trajectory`).
    status : str
        ``completed`` or ``diverged at step k``.
    """
    n = plant.n
    w_max = W_MAX if w_max is None else float(w_max)
    K = np.zeros((n, 2 * n)) if K is None else np.asarray(K, dtype=float)
    X = [np.array(plant.x, dtype=float)]
    U = []
    status = "completed"
    for k in range(steps):
        G = K if rows_gain is None else rows_gain(k)
        u = np.clip(G @ X[-1], -u_max, u_max)
        U.append(u)
        X.append(np.array(plant.step(u), dtype=float))
        if not np.all(np.abs(X[-1][:n]) <= w_max):
            status = f"diverged at step {k + 1}"
            break
    X = np.array(X)
    G = K if rows_gain is None else rows_gain(min(len(U), steps - 1))
    with np.errstate(over="ignore", invalid="ignore"):
        U.append(np.clip(G @ X[-1], -u_max, u_max))
    return X, np.array(U), status
