"""Command-line arguments of the beam model, shared by every CLI that takes them.

Every CLI validates beam parameters through :class:`sim.params.ModelSpec`
and reports a bad value in one line with exit status 2 (:func:`run_main`).
"""

from __future__ import annotations

import argparse
import sys

from sim.errors import SoftArmError
from sim.params import BC_CHOICES, DAMPING_MODELS, BeamParams, ModelSpec

__all__ = ["ArgumentParser", "add_model_arguments", "spec_from_args", "run_main"]


class ArgumentParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose usage errors are one line on stderr, exit status 2.

    (The stock parser prints the whole usage block first.) Sub-parsers made by
    ``add_subparsers`` inherit the class.
    """

    def error(self, message):
        self.exit(2, f"error: {self.prog}: {message}\n")


_FIELDS = (("E", "Young's modulus, Pa"), ("rho", "density, kg/m^3"), ("D", "diameter, m"),
           ("L", "length, m"), ("A_c", "cross-section area, m^2"), ("I", "area moment of inertia, m^4"))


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
    for f, h in _FIELDS:
        g.add_argument(f"--{f}", type=float, default=None, dest=f"param_{f}", help=f"{h} (default Table I)")


def spec_from_args(args) -> ModelSpec:
    """The validated ModelSpec of parsed arguments (raises ParameterError naming the field)."""
    base = BeamParams.from_yaml(args.params_yaml).to_dict() if args.params_yaml else BeamParams().to_dict()
    for f, _ in _FIELDS:
        v = getattr(args, f"param_{f}")
        if v is not None:
            base[f] = v
    return ModelSpec(params=BeamParams(**base), n=args.n, bc=args.bc, damping=args.damping,
                     damping_model=args.damping_model)


def run_main(fn, argv=None) -> int:
    """Run ``fn(argv)``; a SoftArmError becomes one line on stderr and exit status 2."""
    try:
        return int(fn(argv) or 0)
    except SoftArmError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ImportError as e:
        from sim.envcheck import missing_module_message
        mod = fn.__module__
        if mod == "__main__":
            spec = getattr(sys.modules["__main__"], "__spec__", None)
            mod = spec.name if spec is not None else "softarm"
        print(missing_module_message(e, "python -m " + mod.split(".")[0]), file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"error: {e.filename}: no such file", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
