"""Command-line arguments of the beam model, shared by every CLI that takes them.

Every CLI validates beam parameters through :class:`sim.params.ModelSpec`
and reports a bad value in one line with exit status 2 (:func:`common.cli_errors.run_main`). The
per-field flags are those of ``dataclasses.fields(BeamParams)``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

from common.errors import ParameterError
from sim.environment import ENVIRONMENTS, Environment, INITIAL_CONDITIONS, PLANTS, parse_gravity
from sim.params import BC_CHOICES, DAMPING_MODELS, BeamParams, ModelSpec

__all__ = ["add_model_arguments", "spec_from_args"]


def add_model_arguments(p: argparse.ArgumentParser, *, n_default: int = 40) -> None:
    """Add ``--n --bc --damping --damping-model --params-yaml`` and one flag per Table I field."""
    g = p.add_argument_group("beam model")
    g.add_argument("--n", type=int, default=n_default, help=f"number of segments N (default {n_default})")
    g.add_argument("--bc", default="paper", help=f"boundary conditions: {' | '.join(BC_CHOICES)} (default paper)")
    g.add_argument("--damping", type=float, default=0.0,
                   help="structural damping: Kelvin-Voigt tau in s, or modal zeta (default 0)")
    g.add_argument("--damping-model", default="kelvin_voigt",
                   help=f"{' | '.join(DAMPING_MODELS)} (default kelvin_voigt)")
    g.add_argument("--params-yaml", default=None, help="YAML file of beam parameters in SI units")
    for f in dataclasses.fields(BeamParams):
        g.add_argument(f"--{f.name}", type=float, default=None, dest=f"param_{f.name}",
                       help=f"{f.metadata['help']} (default Table I)")


def spec_from_args(args) -> ModelSpec:
    """The validated ModelSpec of parsed arguments (raises ParameterError naming the field)."""
    base = BeamParams.from_yaml(args.params_yaml).to_dict() if args.params_yaml else BeamParams().to_dict()
    for f in dataclasses.fields(BeamParams):
        v = getattr(args, f"param_{f.name}")
        if v is not None:
            base[f.name] = v
    return ModelSpec(params=BeamParams(**base), n=args.n, bc=args.bc, damping=args.damping,
                     damping_model=args.damping_model)


def add_plant_arguments(p: argparse.ArgumentParser, *, initial_choices=None) -> None:
    """Add the plant, initial-shape and environment flags (``sim.plant``; docs/NONLINEAR.md)."""
    g = p.add_argument_group("plant and environment (not part of the gains' model hash)")
    g.add_argument("--plant", default="linear", help=f"{' | '.join(PLANTS)}: the linear exact-ZOH beam, or the "
                   "Cosserat rod (PyElastica; always clamped-free, --bc names the gains' design model) "
                   "(default linear)")
    g.add_argument("--initial-condition", default="paper",
                   help=f"{' | '.join(initial_choices or INITIAL_CONDITIONS)}: eq. (14) (on the rod: its clamped "
                   "part), the static deflection under a tip force (the rod: the exact elastica), or at rest "
                   "(default paper)")
    g.add_argument("--amplitude", type=float, default=None,
                   help="tip deflection of the initial shape, m (default: paper 1 (eq. 14), tip-load 0.001)")
    g.add_argument("--environment", default=None, help=f"named environment: {' | '.join(ENVIRONMENTS)} "
                   "(the flags below override its values; default vacuum)")
    g.add_argument("--gravity", default=None, metavar="GX,GY",
                   help="gravity in the plane of the arm, m/s^2, lab frame (x: root to tip at rest) (default 0,0)")
    g.add_argument("--fluid-density", type=float, default=None, help="surrounding fluid, kg/m^3: buoyancy and "
                   "added mass (default 0)")
    g.add_argument("--added-mass", type=float, default=None, help="added-mass coefficient C_a (default 1)")
    g.add_argument("--drag", type=float, default=None, help="Morison drag coefficient C_d (default 0; 1.2 a "
                   "cylinder)")
    g.add_argument("--elements-per-segment", type=int, default=None,
                   help="rod elements per segment (default 4, at least 80 elements in all)")
    g.add_argument("--shear-modulus", type=float, default=None, metavar="G",
                   help="the rod's shear modulus G, Pa (default E/3, incompressible)")


def plant_from_args(args):
    """``(kind, initial_condition, amplitude, Environment, rod options)`` of parsed plant flags."""

    if args.plant not in PLANTS:
        raise ParameterError("plant", args.plant, f"must be one of {', '.join(PLANTS)}")
    if args.initial_condition not in INITIAL_CONDITIONS:
        raise ParameterError("initial-condition", args.initial_condition,
                             f"must be one of {', '.join(INITIAL_CONDITIONS)}")
    if args.amplitude is not None and not math.isfinite(args.amplitude):
        raise ParameterError("amplitude", args.amplitude, "must be a finite tip deflection, m")
    if args.environment is not None and args.environment not in ENVIRONMENTS:
        raise ParameterError("environment", args.environment, f"must be one of {', '.join(ENVIRONMENTS)}")
    env = ENVIRONMENTS[args.environment or "vacuum"].to_dict()
    if args.gravity is not None:
        env["gravity"] = list(parse_gravity(args.gravity))
    for name in ("fluid_density", "added_mass", "drag"):
        if getattr(args, name) is not None:
            env[name] = getattr(args, name)
    env["gravity"] = tuple(env["gravity"])
    rod = {}
    if args.elements_per_segment is not None:
        rod["elements_per_segment"] = args.elements_per_segment
    if getattr(args, "shear_modulus", None) is not None:
        rod["shear_modulus"] = args.shear_modulus
    return args.plant, args.initial_condition, args.amplitude, Environment(**env), rod
