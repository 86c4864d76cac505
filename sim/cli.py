"""Command-line arguments of the beam model, shared by every CLI that takes them.

Every CLI validates beam parameters through :class:`sim.params.ModelSpec`
and reports a bad value in one line with exit status 2 (:func:`common.cli.run_main`). The
per-field flags are those of ``dataclasses.fields(BeamParams)``.
"""

from __future__ import annotations

import argparse
import dataclasses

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
