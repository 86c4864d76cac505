"""The plants' shared vocabulary: plant kinds, initial shapes, and what surrounds the arm.

Below both plants (:mod:`sim.plant`, :mod:`sim.rod`) and the CLI (:mod:`sim.model_args`), so none of
them imports another for it. Formulas: docs/NONLINEAR.md.
"""

from __future__ import annotations

import dataclasses
import math

from common.errors import ParameterError

__all__ = ["PLANTS", "INITIAL_CONDITIONS", "ENVIRONMENTS", "Environment", "parse_gravity"]

PLANTS = ("linear", "cosserat")
INITIAL_CONDITIONS = ("paper", "tip-load", "zero")


@dataclasses.dataclass(frozen=True)
class Environment:
    """What surrounds the rod (defaults: the paper's weightless arm in vacuum).

    Attributes
    ----------
    gravity : tuple of float
        (g_x, g_y), m/s^2, lab frame: x along the undeformed arm (root to tip), y transverse.
    fluid_density : float
        rho_f, kg/m^3 (0: none). Buoyancy -rho_f A g per length; added mass C_a rho_f A per length.
    added_mass : float
        C_a (1.0: potential flow about a circular cylinder); used only with a fluid.
    drag : float
        Morison drag coefficient C_d on the normal velocity (0: none; 1.2 a cylinder at
        Re ~ 1e3-1e5): force per length -1/2 rho_f C_d D |v_n| v_n.
    """

    gravity: tuple = (0.0, 0.0)
    fluid_density: float = 0.0
    added_mass: float = 1.0
    drag: float = 0.0

    def __post_init__(self):
        g = tuple(float(v) for v in self.gravity)
        if len(g) != 2 or not all(math.isfinite(v) for v in g):
            raise ParameterError("gravity", self.gravity, "must be two finite numbers GX,GY (m/s^2)")
        object.__setattr__(self, "gravity", g)
        for name in ("fluid_density", "added_mass", "drag"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ParameterError(name.replace("_", "-"), v, "must be a finite number >= 0")
            object.__setattr__(self, name, float(v))
        if self.drag > 0 and self.fluid_density == 0:
            raise ParameterError("drag", self.drag, "Morison drag needs a fluid: give --fluid-density")

    @property
    def is_vacuum(self) -> bool:
        """No gravity and no fluid: the paper's weightless arm."""
        return self.gravity == (0.0, 0.0) and self.fluid_density == 0.0

    def to_dict(self) -> dict:
        return {"gravity": list(self.gravity), "fluid_density": self.fluid_density,
                "added_mass": self.added_mass, "drag": self.drag}


#: Named environments (``--environment``): the hydrogel arm in fresh water (its weight less the
#: buoyancy, added mass, drag), a density-matched fluid (neutrally buoyant), and none.
ENVIRONMENTS = {
    "vacuum": Environment(),
    "water": Environment(gravity=(0.0, -9.81), fluid_density=1000.0, added_mass=1.0, drag=1.2),
    "matched-water": Environment(gravity=(0.0, -9.81), fluid_density=1100.0, added_mass=1.0, drag=1.2),
}


def parse_gravity(text: str) -> tuple:
    """``"GX,GY"`` (m/s^2) -> (gx, gy); a bad value is a ParameterError naming it."""
    try:
        parts = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise ParameterError("gravity", text, "must be GX,GY in m/s^2 (e.g. 0,-9.81)") from None
    if len(parts) != 2 or not all(math.isfinite(v) for v in parts):
        raise ParameterError("gravity", text, "must be GX,GY in m/s^2 (e.g. 0,-9.81)")
    return tuple(parts)
