"""Beam parameters (paper Table I), the model specification, and its canonical hash.

All quantities are SI. The defaults are the printed values of Table I:

====  ==========================  ==============  ==========
name  meaning                     printed         SI
====  ==========================  ==============  ==========
E     Young's modulus at 25 C      5.0 kPa         5.0e3 Pa
rho   mass density                 1.1 g/cm^3      1.1e3 kg/m^3
D     diameter                     5.0 cm          0.05 m
L     length                       1.0 m           1.0 m
A_c   cross-section area           19.6 cm^2       1.96e-3 m^2
I     area moment of inertia       30.7 cm^4       3.07e-7 m^4
====  ==========================  ==============  ==========

(A_c and I are the printed values, not recomputed from D: pi D^2/4 = 19.63 cm^2 and
pi D^4/64 = 30.68 cm^4 agree to the printed digits.)

This module imports only the standard library, numpy and yaml so that the segment
nodes can use :func:`model_hash` without scipy.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import warnings
from pathlib import Path

from common.errors import ModelWarning, ParameterError

__all__ = ["BeamParams", "ModelSpec", "BC_CHOICES", "DAMPING_MODELS", "model_hash", "W_MAX"]

#: Boundary-condition variants. ``paper``: eq. (5) as printed (pinned root, sliding
#: tip). ``clamped``: a correct clamped-free (cantilever) stencil.
BC_CHOICES = ("paper", "clamped")

#: Divergence bound on every segment's deflection |w_i|, m: a run (node graph or offline) whose
#: state leaves it is unstable, and the simulator node stops it (parameter ``w_max``).
W_MAX = 10.0

#: Structural damping models. ``kelvin_voigt``: ``damping`` is a retardation time
#: tau in s, internal damping force ``tau * b^2 w_xxxxt`` (modal damping ratio
#: ``tau * omega_k / 2``, growing with frequency). ``modal``: ``damping`` is a
#: dimensionless damping ratio zeta applied to every mode of the discrete model.
DAMPING_MODELS = ("kelvin_voigt", "modal")


@dataclasses.dataclass(frozen=True)
class BeamParams:
    """Material and geometric properties of the beam, SI units.

    Parameters
    ----------
    E : float
        Young's modulus, Pa.
    rho : float
        Mass density, kg/m^3.
    D : float
        Diameter, m.
    L : float
        Length, m.
    A_c : float
        Cross-section area, m^2.
    I : float
        Area moment of inertia about the neutral axis, m^4.
    """

    # ``metadata["help"]`` is the one short description of each field (CLI flags, node parameters).
    E: float = dataclasses.field(default=5.0e3, metadata={"help": "Young's modulus, Pa"})
    rho: float = dataclasses.field(default=1.1e3, metadata={"help": "density, kg/m^3"})
    D: float = dataclasses.field(default=0.05, metadata={"help": "diameter, m"})
    L: float = dataclasses.field(default=1.0, metadata={"help": "length, m"})
    A_c: float = dataclasses.field(default=19.6e-4, metadata={"help": "cross-section area, m^2"})
    I: float = dataclasses.field(default=30.7e-8, metadata={"help": "area moment of inertia, m^4"})  # noqa: E741

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ParameterError(f.name, v, "must be a real number")
            if not math.isfinite(v) or v <= 0:
                raise ParameterError(f.name, v, "must be finite and > 0")
            object.__setattr__(self, f.name, float(v))
        if self.L < 20 * self.D:
            warnings.warn(
                f"L={self.L} m < 20 D={20 * self.D} m: the Euler-Bernoulli assumption "
                "of the paper (L >= 20 D) does not hold", ModelWarning, stacklevel=3)

    @property
    def b2(self) -> float:
        """b^2 = E I / (rho A_c) of eq. (1), m^4/s^2."""
        return self.E * self.I / (self.rho * self.A_c)

    @property
    def b(self) -> float:
        """b = sqrt(E I / (rho A_c)), m^2/s."""
        return math.sqrt(self.b2)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "BeamParams":
        """Build from a mapping of SI values; unknown keys are an error naming the key."""
        if not isinstance(d, dict):
            raise ParameterError("params", d, "must be a mapping of field: value")
        names = {f.name for f in dataclasses.fields(cls)}
        for k in d:
            if k not in names:
                raise ParameterError(k, d[k], f"unknown beam parameter (known: {sorted(names)})")
        return cls(**d)

    @classmethod
    def from_yaml(cls, path) -> "BeamParams":
        """Load from a YAML file holding a mapping of SI values (missing keys: Table I)."""
        import yaml  # yaml: only for a model file (arm's nodes import sim.params)
        text = Path(path).read_text()
        try:
            d = yaml.safe_load(text) or {}
        except yaml.YAMLError as e:
            raise ParameterError("params_yaml", str(path), f"not valid YAML ({e.__class__.__name__})") from None
        if isinstance(d, dict) and "beam" in d and isinstance(d["beam"], dict):
            d = d["beam"]
        return cls.from_dict(d)


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """Everything that defines the semi-discrete model: what the gain files hash.

    Parameters
    ----------
    params : BeamParams
        Material and geometry.
    n : int
        Number of segments N (>= 4); nodes at x_j = j L / N, j = 1..N.
    bc : {"paper", "clamped"}
        Boundary-condition variant, see :data:`BC_CHOICES`.
    damping : float
        Structural damping (>= 0); meaning set by ``damping_model``. 0 is the paper.
    damping_model : {"kelvin_voigt", "modal"}
        See :data:`DAMPING_MODELS`.
    """

    params: BeamParams = dataclasses.field(default_factory=BeamParams)
    n: int = 40
    bc: str = "paper"
    damping: float = 0.0
    damping_model: str = "kelvin_voigt"

    def __post_init__(self):
        if not isinstance(self.params, BeamParams):
            raise ParameterError("params", self.params, "must be a BeamParams")
        if isinstance(self.n, bool) or not isinstance(self.n, numbers.Integral) or self.n < 4:
            raise ParameterError("n", self.n, "number of segments must be an integer >= 4")
        object.__setattr__(self, "n", int(self.n))
        if self.bc not in BC_CHOICES:
            raise ParameterError("bc", self.bc, f"unknown boundary condition (choose from {', '.join(BC_CHOICES)})")
        if self.damping_model not in DAMPING_MODELS:
            raise ParameterError("damping_model", self.damping_model,
                                 f"unknown damping model (choose from {', '.join(DAMPING_MODELS)})")
        d = self.damping
        if isinstance(d, bool) or not isinstance(d, numbers.Real) or not math.isfinite(d) or d < 0:
            raise ParameterError("damping", d, "must be a finite number >= 0")
        object.__setattr__(self, "damping", float(d))

    @property
    def h(self) -> float:
        """Segment length h = L / N, m."""
        return self.params.L / self.n

    def canonical(self) -> str:
        """Canonical JSON serialisation (sorted keys, floats as ``repr``): the hash input."""
        d = {
            "params": {k: repr(float(v)) for k, v in sorted(self.params.to_dict().items())},
            "n": int(self.n),
            "bc": self.bc,
            "damping": repr(float(self.damping)),
            "damping_model": self.damping_model if self.damping > 0 else "none",
        }
        return json.dumps(d, sort_keys=True, separators=(",", ":"))

    @property
    def hash(self) -> str:
        """``"sha256:<hex>"`` of :meth:`canonical`."""
        return "sha256:" + hashlib.sha256(self.canonical().encode()).hexdigest()

    def replace(self, **changes) -> "ModelSpec":
        return dataclasses.replace(self, **changes)


def model_hash(spec: ModelSpec) -> str:
    """The model hash written into gain files, ``"sha256:<hex>"``."""
    return spec.hash
