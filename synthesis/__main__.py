"""``python -m synthesis``: design gains and write a gain directory; ``python -m synthesis check DIR``.

Exit status 0 on success, 2 on bad input or a refused/failed computation (one line on stderr).
"""

from __future__ import annotations

import argparse
import os
import math
import re
import shlex
import sys

from common.blas import blas_threads
from common.cli_errors import run_main, usage_error
from common.errors import ParameterError, UsageError
from sim.model_args import add_model_arguments, spec_from_args
from sim.params import BC_CHOICES
from sim.simulate import settling_text
from synthesis.defaults import (DEFAULT_K_MAX, DEFAULT_MAX_SECONDS, DEFAULT_METHOD, DEFAULT_RATE_HZ, DEFAULT_WEIGHTS,
                                METHODS, PATTERNS)
from synthesis.scenarios import parse_e_range, radii_text

__all__ = ["main", "design_parser", "check_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse that raises ParameterError (one line, exit 2 through run_main) instead of exiting."""

    def error(self, message):
        raise UsageError(usage_error(self.prog, message))


#: Without -v and off a terminal, every this many iterations gets a progress line.
PROGRESS_EVERY = 50
_ITERATION = re.compile(r"iteration (\d+)")


class Progress:
    """Progress of a design for a person: every line goes to the full log; stderr gets the stage lines
    and, for the iterations, one updating line on a terminal, every :data:`PROGRESS_EVERY`th one
    elsewhere, or each with ``verbose``.

    Parameters
    ----------
    stream : file
        Where progress is shown (stderr).
    verbose : bool
    tty : bool, optional
        Whether ``stream`` is a terminal (default: ``stream.isatty()``).
    """

    def __init__(self, stream, verbose: bool = False, tty: bool | None = None):
        self.stream, self.verbose = stream, verbose
        self.tty = stream.isatty() if tty is None else tty
        self.lines = []
        self._status = False

    def __call__(self, line: str) -> None:
        self.lines.append(line)
        m = _ITERATION.search(line)
        if self.verbose:
            print(line, file=self.stream, flush=True)
        elif m is None:
            self.clear()
            print(line, file=self.stream, flush=True)
        elif self.tty:
            self.stream.write("\r\x1b[K" + line[: 150])
            self.stream.flush()
            self._status = True
        elif int(m.group(1)) % PROGRESS_EVERY == 0:
            print(line, file=self.stream, flush=True)

    def clear(self) -> None:
        """End the updating line (before other output)."""
        if self._status:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._status = False

    def log_bytes(self) -> bytes:
        return ("\n".join(self.lines) + "\n").encode()


def design_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m synthesis",
                description="Design tridiagonal state-feedback gains for the segmented arm and write a gain "
                            "directory (segment_NN.yaml, K.npz, report.json, PNG). "
                            "'python -m synthesis check DIR' re-certifies one.")
    add_model_arguments(p)
    p.add_argument("--out", required=True,
                   help="gain directory to write: new, empty, or an earlier output of this tool (replaced "
                        "atomically); anything else is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --out even if it holds files this tool did not write")
    p.add_argument("--method", default=DEFAULT_METHOD,
                   help=f"{' | '.join(METHODS)} (default {DEFAULT_METHOD}: the default design, "
                        "docs/FAULT_TOLERANCE.md)")
    p.add_argument("--k-max", type=float, default=DEFAULT_K_MAX,
                   help=f"bound |k_ij| <= k_max on every gain entry (default {DEFAULT_K_MAX:g})")
    p.add_argument("--weights", default=None,
                   help=f"regulated output weights 'x=..,v=..,u=..[,D]' or 'paper' (default: {DEFAULT_WEIGHTS} "
                        "for sampled, paper for the others)")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ,
                   help=f"node control rate, Hz (default {DEFAULT_RATE_HZ:g})")
    p.add_argument("--E-range", dest="e_range", default=None,
                   help="Young's modulus range LO,HI as factors of E for the fault scenarios, checked at LO, 1 "
                        "and HI (default 0.5,2)")
    p.add_argument("--delay", action="store_true",
                   help="sampled design with the neighbours' terms one sample late")
    p.add_argument("--pattern", default="tridiagonal", help=f"{' | '.join(PATTERNS)} (default tridiagonal)")
    p.add_argument("--solver", default=None,
                   help="LMI solver of alg1-3: auto (default: lowrank, then CVXOPT, CLARABEL, SCS), lowrank, "
                        "CVXOPT, ...")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")
    p.add_argument("--starts", type=int, default=1, help="random starts besides the fixed ones (default 1)")
    p.add_argument("--maxiter", type=int, default=300, help="L-BFGS-B iterations per start (default 300)")
    p.add_argument("--select", default=None,
                   help="criterion | gamma: which iterate to return (default criterion for sampled, gamma otherwise)")
    p.add_argument("--time-limit", type=float, default=None,
                   help="optional wall-time budget of the search, s (default: none, the iteration limits end it; "
                        "when the budget runs out the best iterate so far is kept and the result depends on the "
                        "machine's load)")
    p.add_argument("--force", action="store_true", help="write gains even if unstable at the rate")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress at all (the result line only)")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="a progress line for every iteration (default: one updating line on a terminal, "
                        f"else every {PROGRESS_EVERY}th iteration; the full log is always in OUT/synthesis.log)")
    return p


def check_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m synthesis check",
                description="Re-certify a gain directory: every YAML against K.npz, the model hash, "
                            "gamma_paper_plant and the objective gamma, the spectral radii.")
    p.add_argument("dir", help="gain directory")
    p.add_argument("--n", type=int, default=None, help="expected number of segments")
    p.add_argument("--bc", default=None, help="expected boundary conditions")
    p.add_argument("--rate", type=float, default=None, help="expected control rate, Hz")
    p.add_argument("--allow-unstable", action="store_true",
                   help="accept a set whose ZOH loop is unstable at its rate (refused otherwise, forced or not)")
    p.add_argument("--full", action="store_true",
                   help="also the loops without reconfiguration, the post-failure responses and every pair of "
                        "non-adjacent dead segments (slower)")
    p.add_argument("--no-latency", action="store_true",
                   help="leave out the line of the largest uniform command latency the nominal loop holds "
                        "(synthesis.latency; about a second at N = 40)")
    return p


def _design_main(argv):
    args = design_parser().parse_args(argv)
    for name, v in (("starts", args.starts), ("maxiter", args.maxiter)):
        if v < 0 or (name == "maxiter" and v == 0):
            raise ParameterError(f"--{name}", v, "must be a positive integer")
    spec = spec_from_args(args)
    # imported here: the design modules add about 0.3 s, which --help and a usage error do not pay
    from synthesis.run import run  # 0.3 s of design modules: not for --help or a usage error
    if args.time_limit is not None and not args.time_limit > 0:
        raise ParameterError("--time-limit", args.time_limit, "must be > 0 (s)")
    prog = Progress(sys.stderr, verbose=args.verbose)
    if args.quiet:
        prog.stream = open(os.devnull, "w")
    cmd = "python -m synthesis " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    rep = run(spec, args.out, method=args.method, k_max=args.k_max, weights=args.weights, rate_hz=args.rate,
              delay=args.delay, pattern=args.pattern, solver=args.solver, seed=args.seed, n_random=args.starts,
              maxiter=args.maxiter, force=args.force, select=args.select,
              max_seconds=DEFAULT_MAX_SECONDS if args.time_limit is None else args.time_limit,
              figures=not args.no_figures, progress=prog, command=cmd,
              e_range=None if args.e_range is None else parse_e_range(args.e_range), overwrite=args.overwrite,
              log=prog.log_bytes)
    prog.clear()
    if not args.quiet:
        print(f"full log: {os.path.join(args.out, 'synthesis.log')}", file=sys.stderr, flush=True)
    print(_summary(rep, args.out), flush=True)
    return 0


def _fmt(x, f=".6g"):
    return "inf" if isinstance(x, float) and math.isinf(x) else format(x, f)


def _effort(u) -> str:
    return "n/a (unstable)" if u is None else format(u, ".3g")


def _radii(m) -> str:
    """The labelled spectral radii (``synthesis.scenarios.radii_text``), or the three plain loops of a
    report without a scenario table."""
    if m.get("radii"):
        return radii_text(m["radii"])
    return (f"spectral radii: nominal {m['spectral_radius_zoh']:.6f}, delay {m['spectral_radius_zoh_delay']:.6f}, "
            f"one dead without fallback rows {m['spectral_radius_one_dead_no_fallback_rows']:.6f}")


def _summary(rep, out) -> str:
    conv = "converged" if rep.get("converged") else f"not converged ({rep.get('message', '')})"
    return (f"{out}: {rep['method']} N={rep['n']} bc={rep['bc']}  gamma_objective {_fmt(rep['gamma_certified'])} "
            f"(centralised lower bound {_fmt(rep['gamma_lower_bound'])}, {rep['gamma_lower_bound_method']})  "
            f"paper-plant gamma {_fmt(rep['gamma_paper_plant'])} "
            f"(lower bound {_fmt(rep['gamma_paper_plant_lower_bound'])})  "
            f"at {rep['rate_hz']:g} Hz {_radii(rep)}  "
            f"settling {settling_text(rep)}  max|u| {_effort(rep['max_abs_u'])}  max|k| {rep['max_abs_k']:.3g}  "
            + _ft_summary(rep) + f"search {conv}  design wall time {rep['wall_time_s']:.1f} s")


def _ft_summary(rep) -> str:
    ft = rep.get("fault_tolerance")
    if not ft:
        return ""
    w0 = ft["worst_required_no_reconfig"]
    s = (f"worst scenario without reconfiguration {w0['rho']:.6f} ('{w0['name']}')  ")
    if "worst_tip_settling" in ft:
        s += (f"worst post-failure settling {_worst_settling_text(ft['worst_tip_settling'])} (without "
              f"reconfiguration {_worst_settling_text(ft['worst_tip_settling_no_reconfig'])})  ")
    return s


def _worst_settling_text(w) -> str:
    """``"1.07 s ('dead 36 E x2')"``, ``"not settled within 20 s (...)"`` or ``"unstable (...)"``."""
    return f"{settling_text(w)} ('{w['name']}')"


def _check_main(argv):
    args = check_parser().parse_args(argv)
    if args.n is not None and args.n < 4:
        raise ParameterError("--n", args.n, "number of segments must be an integer >= 4")
    if args.bc is not None and args.bc not in BC_CHOICES:
        raise ParameterError("--bc", args.bc, f"must be one of {' | '.join(BC_CHOICES)}")
    # imported here: the evaluation modules add about 0.3 s, which --help and a usage error do not pay
    from synthesis.check import check  # 0.3 s of evaluation modules: not for --help or a usage error
    m = check(args.dir, n=args.n, bc=args.bc, rate_hz=args.rate, full=args.full, allow_unstable=args.allow_unstable)
    if m.get("warning"):
        print(m["warning"], file=sys.stderr)
    ft = m["fault_tolerance"]
    if ft is None:             # accepted with --allow-unstable although a scenario fails
        print(f"{args.dir}: ACCEPTED (unstable)  N={m['n']} {m['method']}  rho_zoh {m['spectral_radius_zoh']:.6f} "
              f"at {m['rate_hz']:g} Hz  settling {settling_text(m)}")
        return 0
    extra = ""
    if args.full:
        extra = (f"  without reconfiguration {ft['worst_required_no_reconfig']['rho']:.6f} "
                 f"('{ft['worst_required_no_reconfig']['name']}')")
        if "worst_tip_settling" in ft:
            extra += (f"  worst post-failure settling {_worst_settling_text(ft['worst_tip_settling'])}, without "
                      f"reconfiguration {_worst_settling_text(ft['worst_tip_settling_no_reconfig'])}")
        if "worst_pair" in ft:
            extra += (f"  worst pair {ft['worst_pair']['rho']:.6f} ('{ft['worst_pair']['name']}', without "
                      f"reconfiguration {ft['worst_pair_no_reconfig']['rho']:.6f})")
    print(f"{args.dir}: OK  N={m['n']} {m['method']}  gamma_objective {_fmt(m['gamma_certified'])}  "
          f"gamma_paper_plant {_fmt(m['gamma_paper_plant'])}  at {m['rate_hz']:g} Hz {_radii(m)}  "
          f"settling {settling_text(m)}  ({len(ft['scenarios'])} required scenarios, "
          f"{'fallback rows' if m['fallback_rows'] else 'no fallback rows'}){extra}")
    if not args.no_latency:
        from synthesis.check import gain_dir_model  # the check verb only: --help and design need not load it
        from synthesis.latency import design_latency, latency_text  # scipy (expm): the check verb only
        spec, gs = gain_dir_model(args.dir)
        print("  " + latency_text(design_latency(spec, gs.K, m["rate_hz"])))
    return 0


def _main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    # One BLAS thread: the problems are small (<= 320 x 320), and on a shared 2-core machine a
    # second OpenBLAS thread makes them slower (docs/SYNTHESIS.md, "Threads").
    with blas_threads(1):
        if argv and argv[0] == "check":
            return _check_main(argv[1:])
        return _design_main(argv)


def main(argv=None) -> int:
    """Console-script entry point."""
    return run_main(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
