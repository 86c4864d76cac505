"""The fault and model scenarios a gain set is designed and checked against (one home).

Each scenario is a discrete loop at the node rate (zero-order hold, period dt):
``Ad(E) + Bd(E) K_s`` with ``K_s = arm.degraded.rows_in_force(K, dead, fallback)``, E the
Young's modulus scaled by a factor (hydrogel stiffness moves with temperature), or the loop
with the neighbours' terms one sample late (:func:`synthesis.sampled.delay_closed_loop`).

Required scenarios (spectral radius <= :data:`TARGET_RHO` for a fault-tolerant set):

* ``nominal`` (E factor 1), ``nominal E x LO``, ``nominal E x HI``;
* ``delay``: nominal K, E factor 1, the neighbours' states one sample late;
* ``dead j`` for every segment j (E factor 1), and ``dead j E x LO``, ``dead j E x HI``.

Reported only: ``pair j+k``, two dead segments that are not adjacent (E factor 1); for
``k = j + 2`` the segment between them applies its ``fallback_both`` row.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from arm.degraded import rows_in_force
from common.errors import ParameterError
from sim.beam import state_space
from sim.params import ModelSpec, W_MAX

__all__ = ["DEFAULT_E_RANGE", "TARGET_RHO", "SETTLING_REFERENCE_S", "SETTLING_REFERENCE_FACTOR", "settling_reference",
           "Scenario", "scenario_set", "pair_scenarios", "ScenarioModels",
           "parse_e_range", "scenario_table", "worst_scenario", "SCENARIO_HORIZON_S", "settling_order",
           "worst_settling", "RADIUS_LOOPS", "loop_radii", "radii_text"]

#: Default Young's modulus range, as factors of E (``--E-range LO,HI``).
DEFAULT_E_RANGE = (0.5, 2.0)
#: Largest spectral radius a required scenario may have.
TARGET_RHO = 0.999
#: Nominal tip settling (s) of the ``settle`` design, default model (paper bc, Table I, no damping)
#: at 100 Hz, k_max 10: the frozen reference a fault-tolerant design is held to (<= 1.2 x).
SETTLING_REFERENCE_S = {4: 0.86, 6: 0.40, 10: 0.38, 20: 0.41, 40: 0.43, 80: 1.66}
#: Allowed nominal settling of the fault-tolerant design, as a factor of the reference.
SETTLING_REFERENCE_FACTOR = 1.2
#: Horizon of a scenario's response from eq. (14) (the failure at t = 0), s.
SCENARIO_HORIZON_S = 20.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One loop to check.

    Attributes
    ----------
    name : str
        e.g. ``"nominal"``, ``"dead 7 E x0.5"``, ``"delay"``, ``"pair 3+5"``.
    kind : str
        ``nominal``, ``delay``, ``dead`` or ``pair``.
    dead : tuple of int
        Dead segments, 1-based.
    e_factor : float
        Young's modulus as a factor of the model's E.
    required : bool
        Whether a fault-tolerant set must keep it at spectral radius <= TARGET_RHO.
    """

    name: str
    kind: str
    dead: tuple = ()
    e_factor: float = 1.0
    required: bool = True

    @property
    def delay(self) -> bool:
        return self.kind == "delay"


def settling_reference(spec, rate_hz: float):
    """The frozen reference settling (s) for this model and rate, or None where there is none."""
    if rate_hz != 100.0 or spec.n not in SETTLING_REFERENCE_S:
        return None
    default = ModelSpec(n=spec.n)
    return SETTLING_REFERENCE_S[spec.n] if spec.hash == default.hash else None


def parse_e_range(text):
    """``"LO,HI"`` (or a pair) -> (lo, hi) factors of E with ``0 < lo <= 1 <= hi``.

    Raises
    ------
    ParameterError
    """
    try:
        lo, hi = (float(v) for v in (text.split(",") if isinstance(text, str) else text))
    except (TypeError, ValueError):
        raise ParameterError("E-range", text, "must be 'LO,HI' (two factors of E)") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= 1.0 <= hi):
        raise ParameterError("E-range", text, "must satisfy 0 < LO <= 1 <= HI (factors of E)")
    return lo, hi


def _ef(f):
    return f"E x{f:g}"


def scenario_set(n: int, e_range=DEFAULT_E_RANGE) -> list:
    """The required scenarios for N segments (see the module docstring).

    Returns
    -------
    list of Scenario
        3 + 1 + 3N scenarios (E factors LO and HI omitted where they equal 1).
    """
    lo, hi = parse_e_range(e_range)
    fs = [1.0] + [f for f in (lo, hi) if f != 1.0]
    out = [Scenario("nominal" if f == 1.0 else f"nominal {_ef(f)}", "nominal", (), f) for f in fs]
    out.append(Scenario("delay", "delay", (), 1.0))
    for f in fs:
        for j in range(1, n + 1):
            out.append(Scenario(f"dead {j}" if f == 1.0 else f"dead {j} {_ef(f)}", "dead", (j,), f))
    return out


def pair_scenarios(n: int) -> list:
    """Every pair of non-adjacent dead segments (E factor 1), reported, not required."""
    return [Scenario(f"pair {j}+{k}", "pair", (j, k), 1.0, required=False)
            for j in range(1, n + 1) for k in range(j + 2, n + 1)]


class ScenarioModels:
    """The ZOH plants ``(Ad, Bd)`` of one model at each E factor, computed once.

    Parameters
    ----------
    spec : ModelSpec
    dt : float
        Control period, s.
    """

    def __init__(self, spec, dt: float):
        self.spec, self.dt = spec, float(dt)
        self._ab = {}

    def spec_at(self, e_factor: float):
        """The model with E scaled by ``e_factor``."""
        if e_factor == 1.0:
            return self.spec
        p = dataclasses.replace(self.spec.params, E=self.spec.params.E * e_factor)
        return self.spec.replace(params=p)

    def ab(self, e_factor: float = 1.0):
        """``(Ad, Bd)``, shapes (2N, 2N) and (2N, N), of the model at ``e_factor``."""
        if e_factor not in self._ab:
            from sim.simulate import zoh  # scipy: importing synthesis.scenarios stays numpy-only
            A, B, _, _ = state_space(self.spec_at(e_factor))
            self._ab[e_factor] = zoh(A, B, self.dt)
        return self._ab[e_factor]

    def gain(self, scn: Scenario, K, fallback=None) -> np.ndarray:
        """The gain in force in the scenario, shape (N, 2N) (the delay loop: the nominal K)."""
        return rows_in_force(K, scn.dead, fallback)

    def closed_loop(self, scn: Scenario, K, fallback=None):
        """``(Acl, Bin, Ks)``: the scenario's discrete loop, the input matrix of ``Acl = A + Bin Ks``
        and the gain ``Ks`` (for the delay loop ``[K_self, K_nb]``, state ``[x_k; x_k-1]``)."""
        Ad, Bd = self.ab(scn.e_factor)
        Ks = self.gain(scn, K, fallback)
        if scn.delay:
            from synthesis.nonsmooth import delay_augment  # scipy: importing synthesis.scenarios stays numpy-only
            from synthesis.sampled import split_self_neighbours  # scipy: importing synthesis.scenarios stays numpy-only
            A2, B2 = delay_augment(Ad, Bd)
            Ka = np.hstack(split_self_neighbours(Ks))
            return A2 + B2 @ Ka, B2, Ka
        return Ad + Bd @ Ks, Bd, Ks

    def rho(self, scn: Scenario, K, fallback=None) -> float:
        """Spectral radius of the scenario's loop."""
        return float(np.abs(np.linalg.eigvals(self.closed_loop(scn, K, fallback)[0])).max())

    def response(self, scn: Scenario, K, fallback=None, T: float = SCENARIO_HORIZON_S, rho: float | None = None):
        """Tip settling (three states) and max |u| (m/s^2) of the scenario's loop from eq. (14), the
        failure (or the model change) at t = 0.

        Parameters
        ----------
        scn : Scenario
        K : ndarray, shape (N, 2N)
        fallback : dict, optional
        T : float
            Horizon, s.
        rho : float, optional
            The loop's spectral radius if already known (:meth:`rho`).

        Returns
        -------
        dict
            :func:`sim.simulate.settling` over [0, T] (``settling_status`` settled / not settled /
            unstable, ``tip_settling_s`` a number only when settled, ``horizon_s``) and
            ``max_abs_u`` (None when unstable: rho >= 1 or the deflection leaves
            ``sim.params.W_MAX``).
        """
        from sim.simulate import finite_max_abs, paper_initial_condition, settling  # scipy: the import stays numpy-only
        n = self.spec.n
        Acl, _, Ka = self.closed_loop(scn, K, fallback)
        if rho is None:
            rho = float(np.abs(np.linalg.eigvals(Acl)).max())
        x0 = paper_initial_condition(self.spec)
        if scn.delay:
            x0 = np.concatenate([x0, x0])
        steps = int(round(T / self.dt))
        X = np.empty((steps + 1, x0.size))
        X[0] = x0
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(steps):
                X[k + 1] = Acl @ X[k]
            U = X @ Ka.T
            w_peak = finite_max_abs(X[:, :n])
        unstable = rho >= 1.0 or w_peak is None or w_peak > W_MAX
        out = settling(self.dt * np.arange(steps + 1), X[:, n - 1], unstable=unstable)
        out["max_abs_u"] = None if unstable else finite_max_abs(U)
        return out


def settling_order(status: str, tip_settling_s) -> tuple:
    """Sort key of a settling figure, worst last: settled (by time) < not settled < unstable."""
    if status == "settled" and tip_settling_s is not None:
        return (0, float(tip_settling_s))
    return (1 if status == "not settled" else 2, 0.0)


def worst_settling(table, suffix: str = "") -> dict:
    """The row of ``table`` with the worst post-failure settling (``suffix`` "" or "_no_reconfig").

    Returns
    -------
    dict
        ``name``, ``settling_status``, ``tip_settling_s`` (None unless settled), ``horizon_s``.
    """
    st, ts = "settling_status" + suffix, f"tip_settling{suffix}_s"
    w = max(table, key=lambda r: settling_order(r[st], r[ts]))
    return {"name": w["name"], "settling_status": w[st], "tip_settling_s": w[ts], "horizon_s": w["horizon_s"]}


def scenario_table(models: ScenarioModels, K, fallback, scenarios, *, responses: bool = True,
                   no_reconfig: bool = True) -> list:
    """Per scenario: spectral radius, post-failure tip settling and max |u|, with the fallback rows
    in force and without reconfiguration (the nominal rows with the lost terms dropped).

    Parameters
    ----------
    models : ScenarioModels
    K : ndarray, shape (N, 2N)
    fallback : dict or None
        :data:`arm.degraded.FALLBACK_KEYS` -> (N, 2N); None for a format-1 set (then both columns
        are the same loop).
    scenarios : list of Scenario
    responses : bool
        Also simulate (:data:`SCENARIO_HORIZON_S` from eq. (14)) for the settling and max |u| columns.
    no_reconfig : bool
        Also the loops without reconfiguration (the ``..._no_reconfig`` columns).

    Returns
    -------
    list of dict
        Keys ``name, kind, dead, e_factor, required, rho, rho_no_reconfig`` and, with
        ``responses``, ``settling_status, tip_settling_s, max_abs_u`` and the same
        ``settling_status_no_reconfig, tip_settling_no_reconfig_s, max_abs_u_no_reconfig``,
        and ``horizon_s`` (three-state settling of :func:`sim.simulate.settling`:
        ``tip_settling_s`` is null unless settled; ``max_abs_u`` null when unstable).
    """
    rows = []
    for s in scenarios:
        r = {"name": s.name, "kind": s.kind, "dead": list(s.dead), "e_factor": s.e_factor,
             "required": s.required, "rho": models.rho(s, K, fallback)}
        same = fallback is None or not s.dead
        if not no_reconfig:
            rows.append(r)
            continue
        r["rho_no_reconfig"] = r["rho"] if same else models.rho(s, K, None)
        if responses:
            after = models.response(s, K, fallback, rho=r["rho"])
            before = after if same else models.response(s, K, None, rho=r["rho_no_reconfig"])
            r.update({"settling_status": after["settling_status"], "tip_settling_s": after["tip_settling_s"],
                      "max_abs_u": after["max_abs_u"],
                      "settling_status_no_reconfig": before["settling_status"],
                      "tip_settling_no_reconfig_s": before["tip_settling_s"],
                      "max_abs_u_no_reconfig": before["max_abs_u"], "horizon_s": after["horizon_s"]})
        rows.append(r)
    return rows


def worst_scenario(table, key: str = "rho", required: bool = True):
    """The row with the largest ``key`` among the (required) scenarios, or None."""
    rows = [r for r in table if r["required"]] if required else list(table)
    return max(rows, key=lambda r: r[key]) if rows else None


#: The spectral radii a gain set is summed up by, one per loop (key -> what the loop is). Every
#: check line, report and quoted figure names its radius by one of these keys.
RADIUS_LOOPS = {
    "nominal": "nominal ZOH loop (E x1, every segment alive)",
    "delay": "nominal rows, the neighbours' states one sample late",
    "e_range": "nominal rows, Young's modulus at the E range's ends",
    "one_dead_fallback_rows": "one segment dead (E x1), its neighbours on their fallback rows",
    "one_dead_no_fallback_rows": "one segment dead (E x1), its neighbours only drop its terms (no fallback rows)",
    "one_dead_e_range_fallback_rows": "one segment dead at the E range's ends, fallback rows in force",
    "worst_required": "the worst required scenario (any of the above with the rows in force)",
}

#: Short labels of :data:`RADIUS_LOOPS` for one-line output.
_SHORT = {"nominal": "nominal", "delay": "delay", "e_range": "E range",
          "one_dead_fallback_rows": "one dead with fallback rows",
          "one_dead_no_fallback_rows": "one dead without fallback rows",
          "one_dead_e_range_fallback_rows": "one dead at E range ends with fallback rows",
          "worst_required": "worst required"}


def loop_radii(table, *, rho_zoh: float, rho_delay: float, rho_one_dead: float, one_dead_segment: int,
               fallback_rows: bool) -> dict:
    """The radii of :data:`RADIUS_LOOPS`, each with the scenario that gives it.

    Parameters
    ----------
    table : list of dict
        Rows of :func:`scenario_table` (required scenarios).
    rho_zoh, rho_delay, rho_one_dead : float
        ``spectral_radius_zoh``, ``..._zoh_delay``, ``..._one_dead`` (lost terms dropped).
    one_dead_segment : int
        The segment (1-based) of ``rho_one_dead``.
    fallback_rows : bool
        The set has fallback rows; without, the fallback-row loops are None.

    Returns
    -------
    dict
        key -> ``{"rho": float, "scenario": str, "loop": str}`` or None where the loop does not
        exist (no fallback rows, no E range).
    """
    def worst(rows):
        if not rows:
            return None
        r = max(rows, key=lambda r: r["rho"])
        return {"rho": r["rho"], "scenario": r["name"]}

    req = [r for r in table if r.get("required", True)]
    out = {
        "nominal": {"rho": rho_zoh, "scenario": "nominal"},
        "delay": {"rho": rho_delay, "scenario": "delay"},
        "e_range": worst([r for r in req if r["kind"] == "nominal" and r["e_factor"] != 1.0]),
        "one_dead_fallback_rows": (worst([r for r in req if r["kind"] == "dead" and r["e_factor"] == 1.0])
                                   if fallback_rows else None),
        "one_dead_no_fallback_rows": {"rho": rho_one_dead, "scenario": f"dead {one_dead_segment}"},
        "one_dead_e_range_fallback_rows": (worst([r for r in req if r["kind"] == "dead" and r["e_factor"] != 1.0])
                                           if fallback_rows else None),
        "worst_required": worst(req),
    }
    for k, v in out.items():
        if v is not None:
            v["loop"] = RADIUS_LOOPS[k]
    return out


def radii_text(radii: dict) -> str:
    """One line: ``spectral radii: nominal 0.971250, delay ..., one dead with fallback rows 0.9937 ('dead 9'), ...``."""
    parts = []
    for k in RADIUS_LOOPS:
        v = radii.get(k)
        if v is None:
            continue
        where = "" if v["scenario"] in ("nominal", "delay") else f" ('{v['scenario']}')"
        parts.append(f"{_SHORT[k]} {v['rho']:.6f}{where}")
    return "spectral radii: " + ", ".join(parts)
