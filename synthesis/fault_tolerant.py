"""Fault-tolerant design: the nominal K and the fallback rows together (method ``fault_tolerant``).

Every required scenario of :mod:`synthesis.scenarios` (nominal, delay, each dead segment, at
the E factors LO, 1, HI) must have spectral radius <= ``TARGET_RHO`` with the fallback rows in
force (:func:`arm.degraded.rows_in_force`), every entry within ``k_max``.

The method, in steps, each with exact gradients of the eigenvalue margins
(:func:`synthesis.nonsmooth.eigen_excess`: ``d lambda = y^H Bd dK x / (y^H x)`` from the
left/right eigenvectors of the scenario's closed loop):

1. the nominal K of the default method ``settle`` (fastest tip settling, the reference);
2. if a nominal loop (E factors, delay) misses the target, K moves: bounded L-BFGS-B over its
   entries on ``J(K) / J(K_0) + MU * sum_s excess_s`` (J the settle cost of
   :class:`synthesis.sampled.SettlingObjective`, ``excess_s = sum_i max(0, |lambda_i| -
   target)^2``) over the scenarios within ``ACTIVE_BAND`` of the target;
3. the fallback rows start as the nominal rows with the lost neighbour's terms dropped (the
   loop without reconfiguration). Dead segment j changes two rows only (``fallback_right`` of
   j-1, ``fallback_left`` of j+1, at most 8 entries), and these enter no other required
   scenario: each failing "dead j" group (its E factors together) is repaired alone by
   bounded L-BFGS-B on its excess, an N-independent number of unknowns per group;
4. if a group cannot be repaired by its two rows, step 2 again over every scenario near the
   target (K and all fallback entries), then step 3 (at most ``JOINT_ROUNDS`` rounds);
5. a group whose post-failure tip settling exceeds ``SETTLE_GOAL_S`` is tuned on its settle
   costs plus ``MU_SETTLE`` times its excess, from two starts; the fastest within the target is kept;
6. ``fallback_both`` of segment i minimises the spectral radius of the pair scenario
   "i-1 + i+1" (reported only) over its two own entries.

The design target is ``TARGET_RHO - DESIGN_MARGIN`` so that the certified figures, recomputed
from the written matrices, clear ``TARGET_RHO``. Results and limits: ``docs/FAULT_TOLERANCE.md``.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import scipy.optimize

from arm.degraded import dropped_terms_rows, row_kind
from sim.params import ModelSpec
from synthesis.nonsmooth import eigen_excess
from synthesis.nonsmooth import GainMap
from synthesis.sampled import SettlingObjective
from synthesis.scenarios import (DEFAULT_E_RANGE, TARGET_RHO, Scenario, ScenarioModels, scenario_set)
from synthesis.structure import free_index

__all__ = ["design_fault_tolerant", "robust_single_k", "fallback_entries", "scenario_excess", "DESIGN_MARGIN"]

#: The design aims at TARGET_RHO - DESIGN_MARGIN.
DESIGN_MARGIN = 5e-4
#: Weight of the scenario excess against the normalised settle costs in step 2b.
MU_SETTLE = 1e7
#: Rounds of step 3 at most.
JOINT_ROUNDS = 3
#: Step 3 optimises over the scenarios whose spectral radius is within this band of the target.
ACTIVE_BAND = 5e-3
#: Post-failure tip settling (s) above which a dead segment's fallback rows are tuned for settling.
SETTLE_GOAL_S = 5.0
#: Weight of the scenario excess against the normalised settle cost in step 3.
MU = 1e5


def fallback_entries(n: int, key: str, i: int):
    """Free entries of segment i's (1-based) row of fallback matrix ``key``: list of column indices
    into the (N, 2N) gain (the own entries and the neighbour that is not lost)."""
    r = i - 1
    if key == "fallback_right":
        cols = [c for c in (r - 1, r) if c >= 0]
    elif key == "fallback_left":
        cols = [c for c in (r, r + 1) if c < n]
    else:
        cols = [r]
    return cols + [n + c for c in cols]


def _group_vars(n: int, j: int):
    """(key, row, col) of the fallback entries that enter scenario "dead j"."""
    v = []
    if j > 1:
        v += [("fallback_right", j - 2, c) for c in fallback_entries(n, "fallback_right", j - 1)]
    if j < n:
        v += [("fallback_left", j, c) for c in fallback_entries(n, "fallback_left", j + 1)]
    return v


def _split_delay_grad(G, n):
    """Gradient w.r.t. ``[K_self, K_nb]`` (N, 4N) -> w.r.t. K (N, 2N)."""
    own = np.zeros((n, 2 * n), dtype=bool)
    own[np.arange(n), np.arange(n)] = True
    own[np.arange(n), n + np.arange(n)] = True
    return np.where(own, G[:, :2 * n], G[:, 2 * n:])


def scenario_excess(models: ScenarioModels, scn: Scenario, K, fallback, target: float):
    """``sum_i max(0, |lambda_i| - target)^2`` of the scenario's loop and its gradient.

    Returns
    -------
    value : float
    G : ndarray, shape (N, 2N)
        d value / d (gain in force), u per state units; row i-1 belongs to whichever row segment
        i applies in the scenario (:func:`arm.degraded.row_kind`).
    rho : float
        Spectral radius of the loop.
    """
    Acl, Bin, _ = models.closed_loop(scn, K, fallback)
    lam = np.linalg.eigvals(Acl)
    rho = float(np.abs(lam).max())
    n = K.shape[0]
    if rho <= target:
        return 0.0, np.zeros((n, 2 * n)), rho
    v, G = eigen_excess(Acl, Bin, target)
    if scn.delay:
        G = _split_delay_grad(G, n)
    if scn.dead:
        cols = np.array(scn.dead) - 1
        G[:, cols] = 0.0
        G[:, n + cols] = 0.0
    return v, G, rho


def _repair_group(models, scenarios, K, fallback, variables, target, k_max, maxiter):
    """Step 2 for one dead segment: L-BFGS-B over its fallback entries (K fixed)."""
    def put(phi):
        for (key, r, c), x in zip(variables, phi):
            fallback[key][r, c] = x

    def f(phi):
        put(phi)
        val, g = 0.0, np.zeros(len(variables))
        for s in scenarios:
            v, G, _ = scenario_excess(models, s, K, fallback, target)
            val += v
            g += np.array([G[r, c] for _, r, c in variables])
        return 1e6 * val, 1e6 * g

    phi0 = np.array([fallback[key][r, c] for key, r, c in variables])
    res = scipy.optimize.minimize(f, phi0, jac=True, method="L-BFGS-B", bounds=[(-k_max, k_max)] * len(phi0),
                                  options={"maxiter": maxiter, "ftol": 1e-15, "gtol": 1e-12})
    put(res.x)
    return res.nfev


def _improve_group(models, scenarios, K, fallback, variables, target, k_max, maxiter, costs, starts):
    """Step 2b for one dead segment whose post-failure tip settles too slowly: L-BFGS-B over its
    fallback entries on ``sum_E J_E / J_E(start) + MU_SETTLE sum_E excess_E`` (J_E the settle
    cost of the degraded loop at E factor E, :meth:`synthesis.sampled.SettlingObjective.cost_of_gain`),
    from each of ``starts`` (theta vectors: the repaired rows, the dropped-term rows); keeps the
    result within the target whose slowest post-failure settling (simulated) is shortest, and
    the current rows if none is better.

    Returns
    -------
    int
        Evaluations.
    """
    def put(phi):
        for (key, r, c), x in zip(variables, phi):
            fallback[key][r, c] = x

    def score(phi):
        put(phi)
        if max(models.rho(s, K, fallback) for s in scenarios) > target + 1e-4:
            return math.inf
        return _slowest_settling(models, scenarios, K, fallback)

    phi_now = np.array([fallback[key][r, c] for key, r, c in variables])
    best = (score(phi_now), phi_now)
    nfev = 0
    for phi0 in starts:
        put(phi0)
        J0 = []
        for s in scenarios:
            J, _ = costs[s.e_factor].cost_of_gain(models.gain(s, K, fallback), grad=False)
            J0.append(J if math.isfinite(J) and J > 0 else 1.0)

        def f(phi):
            put(phi)
            val, g = 0.0, np.zeros(len(variables))
            for s, j0 in zip(scenarios, J0):
                v, G, rho = scenario_excess(models, s, K, fallback, target)
                if rho >= 1.0:
                    return 1e6 * (1.0 + v), 1e6 * np.array([G[r, c] for _, r, c in variables])
                J, GJ = costs[s.e_factor].cost_of_gain(models.gain(s, K, fallback))
                val += J / j0 + MU_SETTLE * v
                g += np.array([GJ[r, c] / j0 + MU_SETTLE * G[r, c] for _, r, c in variables])
            return val, g

        res = scipy.optimize.minimize(f, np.asarray(phi0, dtype=float), jac=True, method="L-BFGS-B",
                                      bounds=[(-k_max, k_max)] * len(phi0), options={"maxiter": maxiter})
        nfev += res.nfev
        sc = score(res.x)
        if sc < best[0]:
            best = (sc, res.x.copy())
    put(best[1])
    return nfev


def _slowest_settling(models, scenarios, K, fallback) -> float:
    """The slowest post-failure tip settling over ``scenarios`` as one number the design compares:
    the time (s) when settled, the horizon (s) when not settled within it, inf when unstable
    (the three states of :meth:`synthesis.scenarios.ScenarioModels.response` in one order)."""
    worst = 0.0
    for s in scenarios:
        r = models.response(s, K, fallback)
        if r["settling_status"] == "settled":
            worst = max(worst, r["tip_settling_s"])
        elif r["settling_status"] == "not settled":
            worst = max(worst, r["horizon_s"])
        else:
            return math.inf
    return worst


def _worst(models, scenarios, K, fallback):
    return max((models.rho(s, K, fallback), s.name) for s in scenarios)


def _joint(models, scenarios, K, fallback, target, k_max, settle_obj, maxiter, progress):
    """Step 3: nominal K and every fallback entry on the settle cost plus the scenario excess
    (``fallback`` None: K alone, the degraded loops dropping the lost terms from the nominal rows)."""
    n = K.shape[0]
    rows, cols = free_index(n)
    fallback_vars = []
    if fallback is not None:
        for j in range(1, n + 1):
            fallback_vars += _group_vars(n, j)
    n_theta = rows.size

    def unpack(z):
        Kz = np.zeros_like(K)
        Kz[rows, cols] = z[:n_theta]
        if fallback is not None:
            for (key, r, c), x in zip(fallback_vars, z[n_theta:]):
                fallback[key][r, c] = x
            _ends(Kz, fallback)
        return Kz

    def f(z):
        Kz = unpack(z)
        J, gJ = settle_obj.value_grad(z[:n_theta])
        g = np.zeros_like(z)
        g[:n_theta] = gJ
        val = 0.0
        for s in scenarios:
            v, G, _ = scenario_excess(models, s, Kz, fallback, target)
            if v == 0.0:
                continue
            val += v
            # Rows segment i applies in s: nominal rows feed theta, fallback rows their entries.
            Gn = np.zeros_like(G)
            for i in range(1, n + 1):
                kind = "nominal" if s.delay else row_kind(i, n, s.dead)
                if kind == "nominal" or (fallback is None and kind != "dead"):
                    Gn[i - 1] = G[i - 1]
            g[:n_theta] += MU * Gn[rows, cols]
            for q, (key, r, c) in enumerate(fallback_vars):
                kind = row_kind(r + 1, n, s.dead) if s.dead else "nominal"
                if {"fallback_left": "left_lost", "fallback_right": "right_lost"}[key] == kind:
                    g[n_theta + q] += MU * G[r, c]
        return J + MU * val, g

    z0 = np.concatenate([K[rows, cols], [fallback[key][r, c] for key, r, c in fallback_vars]])
    it = {"n": 0}

    def cb(z):
        it["n"] += 1
        if progress is not None and it["n"] % 10 == 0:
            progress(f"fault_tolerant joint step: iteration {it['n']}")
    res = scipy.optimize.minimize(f, z0, jac=True, method="L-BFGS-B", bounds=[(-k_max, k_max)] * z0.size,
                                  callback=cb, options={"maxiter": maxiter, "ftol": 1e-15, "gtol": 1e-10})
    return unpack(res.x), res.nit


def robust_single_k(spec, dt: float, *, k_max: float, K0, e_range=DEFAULT_E_RANGE, maxiter: int = 300,
                    rounds: int = JOINT_ROUNDS):
    """The alternative to fallback rows: one K for every required scenario, the degraded loops
    dropping the lost terms (no reconfiguration). L-BFGS-B over K on the settle cost plus the
    scenario excess (the joint step without fallback entries), from ``K0`` (e.g. the ``settle``
    design of :func:`synthesis.design.design`, which calls this module: hence the start is given).

    Returns
    -------
    K : ndarray, shape (N, 2N)
    info : dict
        ``worst_required`` (rho, name), ``wall_time_s``, ``rounds``.
    """
    t0 = time.perf_counter()
    n = spec.n
    K = np.array(K0, dtype=float)
    models = ScenarioModels(spec, dt)
    scenarios = scenario_set(n, e_range)
    target = TARGET_RHO - DESIGN_MARGIN
    done = 0
    for done in range(1, rounds + 1):
        active = [s for s in scenarios if models.rho(s, K, None) > target - ACTIVE_BAND]
        if max(models.rho(s, K, None) for s in scenarios) <= target:
            done -= 1
            break
        obj = SettlingObjective(spec, dt, GainMap(n))
        obj.set_scale(GainMap(n).theta(K0))
        K, _ = _joint(models, active, K, None, target - 2e-4, k_max, obj, maxiter, None)
    return K, {"worst_required": list(_worst(models, scenarios, K, None)), "rounds": done,
               "wall_time_s": time.perf_counter() - t0}


def _ends(K, fallback):
    """The end conventions of :mod:`arm.degraded` (segment 1 has no left, N no right neighbour)."""
    n = K.shape[0]
    fallback["fallback_left"][0] = K[0]
    fallback["fallback_right"][n - 1] = K[n - 1]
    fallback["fallback_both"][0] = fallback["fallback_right"][0]
    fallback["fallback_both"][n - 1] = fallback["fallback_left"][n - 1]


def _design_both(models, K, fallback, k_max, maxiter=60):
    """Step 4: fallback_both of segments 2..N-1 on their pair scenario (reported, not required)."""
    n = K.shape[0]
    out = {}
    for i in range(2, n):
        scn = Scenario(f"pair {i - 1}+{i + 1}", "pair", (i - 1, i + 1), 1.0, required=False)
        cols = fallback_entries(n, "fallback_both", i)
        r0 = models.rho(scn, K, fallback)
        best = (r0, fallback["fallback_both"][i - 1, cols].copy())
        target = r0 - 0.01

        def f(phi):
            fallback["fallback_both"][i - 1, cols] = phi
            v, G, rho = scenario_excess(models, scn, K, fallback, target)
            if rho < best[0]:
                best_update(rho, phi)
            return 1e6 * v, 1e6 * G[i - 1, cols]

        def best_update(rho, phi):
            nonlocal best
            best = (rho, np.array(phi, dtype=float))
        scipy.optimize.minimize(f, best[1].copy(), jac=True, method="L-BFGS-B",
                                bounds=[(-k_max, k_max)] * len(cols), options={"maxiter": maxiter})
        fallback["fallback_both"][i - 1, cols] = best[1]
        out[i] = best[0]
    return out


@dataclasses.dataclass
class _Design:
    """The state of one fault-tolerant design as its steps change it (K, fallback rows, log)."""

    spec: object
    dt: float
    k_max: float
    maxiter: int
    models: ScenarioModels
    scenarios: list
    target: float
    K0: np.ndarray
    K: np.ndarray
    fallback: dict
    say: object
    progress: object
    t0: float = dataclasses.field(default_factory=time.perf_counter)
    info: dict = dataclasses.field(default_factory=lambda: {"steps": []})
    nfev: int = 0

    @property
    def n(self) -> int:
        return self.spec.n

    @property
    def groups(self) -> dict:
        """Dead segment j -> its one-dead scenarios."""
        return {j: [s for s in self.scenarios if s.dead == (j,)] for j in range(1, self.n + 1)}

    @property
    def others(self) -> list:
        """The scenarios without a dead segment (nominal, delay, E range)."""
        return [s for s in self.scenarios if not s.dead]

    def rho(self, scenarios) -> float:
        return max(self.models.rho(s, self.K, self.fallback) for s in scenarios)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


def _repair_groups(d: _Design) -> list:
    """Step 2: each dead segment's fallback rows repaired where its scenarios miss the target;
    returns the segments whose scenarios still miss it."""
    bad = []
    for j, g in d.groups.items():
        if d.rho(g) <= d.target:
            continue
        d.nfev += _repair_group(d.models, g, d.K, d.fallback, _group_vars(d.n, j), d.target, d.k_max,
                                min(d.maxiter, 100))
        if d.rho(g) > d.target:
            bad.append(j)
    return bad


def _joint_step(d: _Design, active: list, label: str) -> float:
    """Step 3: K (and the fallback entries) on the settle cost plus the active scenarios' excess;
    returns the worst nominal/delay/E radius after it."""
    obj = SettlingObjective(d.spec, d.dt, GainMap(d.n))
    obj.set_scale(GainMap(d.n).theta(d.K0))
    d.K, nit = _joint(d.models, active, d.K, d.fallback, d.target - 2e-4, d.k_max, obj, d.maxiter, d.progress)
    rho = d.rho(d.others)
    d.info["steps"].append({"step": label, "iterations": nit, "active_scenarios": len(active),
                            "worst_nominal_delay_E": rho, "time_s": d.elapsed()})
    d.say(f"fault_tolerant: {label} ({nit} iterations, {len(active)} scenarios), worst nominal/delay/E "
          f"{rho:.6f}, {d.elapsed():.1f} s")
    return rho


def _rows_and_rounds(d: _Design) -> list:
    """Steps 3 (where the nominal loops miss), 2 and the joint rounds; returns the failing groups."""
    # Step 3 first where the nominal loops themselves (E range, delay) miss the target: no
    # fallback row can help there.
    rho_o = d.rho(d.others)
    if rho_o > d.target:
        rho_o = _joint_step(d, [s for s in d.others if d.models.rho(s, d.K, d.fallback) > d.target - ACTIVE_BAND],
                            "joint (nominal loops)")
        d.fallback = {k: v.copy() for k, v in dropped_terms_rows(d.K).items()}   # the new K's rows, lost terms dropped
    if rho_o > d.target:
        d.info["steps"].append({"step": "fallback rows", "skipped": "a nominal loop misses the target"})
        return list(d.groups)
    bad = _repair_groups(d)
    d.info["steps"].append({"step": "fallback rows", "groups_failing_after": bad, "time_s": d.elapsed()})
    d.say(f"fault_tolerant: fallback rows, groups still failing {bad}, {d.elapsed():.1f} s")
    rounds = 0
    while bad and rounds < JOINT_ROUNDS:
        rounds += 1
        # Active set: the scenarios near or above the target; the rest are verified after the
        # round (and join the next one if they crossed).
        near = [s for s in d.scenarios if d.models.rho(s, d.K, d.fallback) > d.target - ACTIVE_BAND]
        rho_o = _joint_step(d, near, f"joint round {rounds}")
        bad = _repair_groups(d)
        d.info["steps"][-1]["groups_failing_after"] = bad
        if rho_o > d.target:
            break
    return bad


def _post_failure_settling(d: _Design, bad: list, settle_goal: float) -> None:
    """Step 2b: a dead segment's fallback rows tuned for settling where it exceeds the goal."""
    costs = {}
    slow = []
    for j, g in d.groups.items():
        if j in bad:
            continue
        ts = _slowest_settling(d.models, g, d.K, d.fallback)
        if ts <= settle_goal:
            continue
        for s in g:
            if s.e_factor not in costs:
                costs[s.e_factor] = SettlingObjective(d.models.spec_at(s.e_factor), d.dt, GainMap(d.n))
        gv = _group_vars(d.n, j)
        plain = dropped_terms_rows(d.K)
        d.nfev += _improve_group(d.models, g, d.K, d.fallback, gv, d.target, d.k_max, d.maxiter, costs,
                                 [np.array([d.fallback[k][r, c] for k, r, c in gv]),
                                  np.array([plain[k][r, c] for k, r, c in gv])])
        slow.append((j, ts, _slowest_settling(d.models, g, d.K, d.fallback)))
    d.info["steps"].append({"step": "post-failure settling", "groups": slow, "time_s": d.elapsed()})
    d.say(f"fault_tolerant: post-failure settling improved for {len(slow)} segments, {d.elapsed():.1f} s")


def design_fault_tolerant(spec, dt: float, *, k_max: float, K0, e_range=DEFAULT_E_RANGE,
                          maxiter: int = 300, progress=None, settle_goal: float | None = SETTLE_GOAL_S):
    """Design the nominal K and the fallback rows (the steps of the module docstring).

    Parameters
    ----------
    spec : ModelSpec
    dt : float
        Control period, s.
    k_max : float
        Bound on every entry of K and of the fallback rows.
    e_range : (float, float)
        Young's modulus factors LO, HI.
    K0 : ndarray, shape (N, 2N)
        Nominal start: the ``settle`` design of :func:`synthesis.design.design` (method
        ``fault_tolerant`` there runs it first; this module stays below the dispatch).
    maxiter : int
        L-BFGS-B iterations per step.
    progress : callable, optional
        ``progress(text)``.
    settle_goal : float or None
        Post-failure tip settling (s, 20 s from eq. (14)) above which a dead segment's fallback
        rows are tuned for settling (step 2b); None skips it.

    Returns
    -------
    K : ndarray, shape (N, 2N)
    fallback : dict
        :data:`arm.degraded.FALLBACK_KEYS` -> ndarray (N, 2N).
    info : dict
        Timings, evaluations, which steps ran, the worst required scenario at the design target.
    """
    K = np.array(K0, dtype=float)
    d = _Design(spec=spec, dt=dt, k_max=k_max, maxiter=maxiter, models=ScenarioModels(spec, dt),
                scenarios=scenario_set(spec.n, e_range), target=TARGET_RHO - DESIGN_MARGIN, K0=K0, K=K,
                fallback={k: v.copy() for k, v in dropped_terms_rows(K).items()},
                say=progress or (lambda s: None), progress=progress)
    bad = _rows_and_rounds(d)
    if settle_goal is not None:
        _post_failure_settling(d, bad, settle_goal)
    _ends(d.K, d.fallback)
    both = _design_both(d.models, d.K, d.fallback, k_max)
    _ends(d.K, d.fallback)
    d.info["pair_both_rho"] = {str(i): r for i, r in both.items()}
    d.info["worst_required"] = list(_worst(d.models, d.scenarios, d.K, d.fallback))
    d.info["group_evaluations"] = int(d.nfev)
    d.info["wall_time_s"] = d.elapsed()
    return d.K, d.fallback, d.info


#: Where a fault-tolerant design exists for the default model (paper bc, Table I, no damping
#: unless named), k_max 10, E range 0.5..2: N -> {"rate": (smallest rate on the grid 100 / 200 /
#: 400 / 800 Hz at damping 0, its worst required spectral radius), "damping": (smallest
#: Kelvin-Voigt damping on the grid 1e-4 / 1e-3 / 1e-2 s at 100 Hz, its worst)}; None where the
#: grid has none. Measured by ``scripts/bench/fault_tolerant_limits.py``
#: (``scripts/bench/results/fault_tolerant_limits.jsonl``, ``docs/FAULT_TOLERANCE.md``); at 100 Hz
#: without damping N = 4 .. 40 need neither.
LIMITS = {
    60: {"rate": (200.0, 0.996224), "damping": (1e-4, 0.982933)},
    80: {"rate": (400.0, 0.996864), "damping": (1e-4, 0.994078)},
    120: {"rate": None, "damping": (1e-4, 0.998300)},      # the benchmark's design; rate axis not run
}


def limit_hint(spec, rate_hz: float, k_max: float, e_range=DEFAULT_E_RANGE):
    """The one-line hint of a refused design: the smallest rate or damping at which the grid found
    a fault-tolerant design for this N (the next grid N above it), or None outside the grid's model.

    Returns
    -------
    str or None
    """
    if (spec.hash != ModelSpec(n=spec.n).hash or rate_hz != 100.0 or k_max != 10.0
            or tuple(e_range) != tuple(DEFAULT_E_RANGE)):
        return None
    grid_ns = sorted(n for n in LIMITS if n >= spec.n)
    if not grid_ns:
        return None
    g = LIMITS[grid_ns[0]]
    at = "" if grid_ns[0] == spec.n else f" (grid N={grid_ns[0]})"
    parts = []
    if g.get("rate"):
        parts.append(f"--rate {g['rate'][0]:g} (worst scenario {g['rate'][1]:.6f})")
    if g.get("damping"):
        parts.append(f"--damping {g['damping'][0]:g} --damping-model kelvin_voigt at {rate_hz:g} Hz "
                     f"(worst scenario {g['damping'][1]:.6f})")
    if not parts:
        return None
    return "one exists with " + " or with ".join(parts) + at
