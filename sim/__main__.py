"""``python -m sim``: the beam model's command line (console script ``softarm-model``).

Verbs
-----
``validate --out DIR``
    The validation report (:mod:`sim.validation`): Fig. 2 for both stencils against
    the exact cantilever, eq. (15) against the paper's matrix, the natural-frequency
    table with observed orders; prints the table.
``simulate --out FILE.npz [--K K.npz] [--dt] [--T] [--u-max] [--plant linear|cosserat] [--initial-condition ...]``
    Offline open-loop (no ``--K``) or closed-loop ``u_k = K x_k`` simulation of the linear beam
    (exact zero-order hold) or the Cosserat rod (:mod:`sim.rod`), from eq. (14) or a tip-load
    shape, in an environment (gravity, fluid, drag: the rod); writes ``FILE.npz`` (t, x, u, model,
    plant, status) and a CSV (default ``FILE.csv``) atomically and prints the tip settling time.
    A run that crosses ``--w-max`` stops there, is written with its status and exits 1.
``warm-cache``
    Compile the Cosserat rod's numba kernels into the persistent cache (``$SOFTARM_NUMBA_CACHE``,
    default ``~/.cache/softarm/numba``) so that no later run pays the first compile (~80 s cold on
    two loaded cores); prints the cache directory, its state before and the wall time. A warm
    cache makes it a ~2-5 s no-op. The build step (``make venv``) calls it.

Bad input: one line on stderr naming the value, exit status 2, nothing written.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import sys
from pathlib import Path

import numpy as np

from common.atomic import atomic_paths
from common.cli_errors import ArgumentParser, run_main
from common.errors import ParameterError
from common.outputs import check_file_target
from sim.beam import state_space
from sim.model_args import add_model_arguments, add_plant_arguments, plant_from_args, spec_from_args
from sim.params import W_MAX
from sim.plant import closed_loop, initial_state, make_plant
from sim.rod import cache_files, numba_cache_dir, warm_up

__all__ = ["main", "build_parser"]


def _positive(name, v):
    if not math.isfinite(v) or v <= 0:
        raise ParameterError(name, v, "must be a finite number > 0")
    return v


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="python -m sim", description="Semi-discrete beam model of the segmented soft arm.")
    sub = p.add_subparsers(dest="verb", required=True, metavar="command")

    v = sub.add_parser("validate", help="validation report: Fig. 2, frequency table (PNG, JSON, markdown)",
                       description="Fig. 2 of the paper for both stencils (bc=paper and bc=clamped) against the "
                                   "exact cantilever at --n segments, eq. (15) against the paper's matrix, and the "
                                   "natural-frequency table for N = 10, 20, 40, 80, 160. Model options are "
                                   "validated like every other verb; --bc does not restrict the figures.")
    v.add_argument("--out", required=True, help="output directory: new, empty, or an earlier report of this "
                   "command (replaced atomically); anything else is refused unless --overwrite")
    v.add_argument("--overwrite", action="store_true", help="replace --out even if it holds other files")
    v.add_argument("--T", type=float, default=20.0, help="horizon of Fig. 2, s (default 20)")
    v.add_argument("--dt", type=float, default=0.01, help="output sample period of Fig. 2, s (default 0.01)")
    v.add_argument("--modes", type=int, default=None, help="modes of the exact series (default 4000)")
    add_model_arguments(v)

    sub.add_parser("warm-cache", help="compile the Cosserat rod's numba kernels into the persistent cache",
                   description="Compile (or load) the Cosserat rod's numba kernels on two small rods (bare; in "
                               "water with modal damping) so that every later run starts warm; the cache is "
                               "$SOFTARM_NUMBA_CACHE (default ~/.cache/softarm/numba).")

    s = sub.add_parser("simulate", help="offline open/closed-loop simulation (exact ZOH)")
    s.add_argument("--out", required=True, help="trajectory .npz path (t, x, u, model)")
    s.add_argument("--csv", default=None, help="CSV path (default: --out with suffix .csv)")
    s.add_argument("--overwrite", action="store_true",
                   help="replace --out / --csv even if they are not outputs of this command")
    s.add_argument("--K", default=None, help="gain: .npz file with array K (N x 2N), or a gain directory")
    s.add_argument("--dt", type=float, default=None, help="control period, s (default 0.01)")
    s.add_argument("--T", type=float, default=None, help="horizon, s (default 20)")
    s.add_argument("--w-max", type=float, default=None,
                   help="divergence bound on every |w_i|, m: the run stops there and exits 1 (default 10)")
    s.add_argument("--u-max", type=float, default=None,
                   help="actuator limit, m/s^2: commands saturated at +-u_max, as the segments do (default none)")
    add_model_arguments(s)
    add_plant_arguments(s)
    return p


def _load_gain(path, n):

    path = Path(path)
    if path.is_dir():
        path = path / "K.npz"
    if not path.exists():
        raise ParameterError("K", str(path), "no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "K" not in z.files:
                raise ParameterError("K", str(path), f"no array 'K' in the file (has {z.files})")
            K = np.array(z["K"], dtype=float)
    except (ValueError, OSError) as e:
        if isinstance(e, ParameterError):
            raise
        raise ParameterError("K", str(path), f"not a readable .npz file ({e.__class__.__name__})") from None
    if K.shape != (n, 2 * n):
        raise ParameterError("K", str(path), f"array K has shape {K.shape}, expected ({n}, {2 * n}) for N={n}")
    if not np.all(np.isfinite(K)):
        raise ParameterError("K", str(path), "array K has non-finite entries")
    return K


def _validate(args, argv):
    from sim import validation  # scipy: only the verbs that compute load it

    spec = spec_from_args(args)
    _positive("T", args.T)
    _positive("dt", args.dt)
    modes = validation.EXACT_MODES if args.modes is None else args.modes
    if modes < 1:
        raise ParameterError("modes", modes, "must be an integer >= 1")
    if spec.damping != 0.0:
        raise ParameterError("damping", spec.damping,
                             "the exact reference is the undamped cantilever; validate with damping 0")
    if round(args.T / args.dt) < 1:
        raise ParameterError("T", args.T, "horizon must be at least one sample period")
    cmd = "python -m sim " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    summary = validation.write_report(args.out, spec, T=args.T, dt=args.dt, n_modes=modes, command=cmd,
                                      overwrite=args.overwrite)
    print(validation.format_frequency_table(summary["frequency_table"]))
    fv = summary["fig2_vs_exact_cantilever"]
    print(f"Fig. 2 (N={spec.n}, T={args.T:g} s) max |numerical - exact cantilever|: "
          + ", ".join(f"bc={bc} {d['metrics']['max_abs_error_m']:.3g} m" for bc, d in fv.items())
          + "; exact-series truncation (max-norm estimate) "
          + f"{fv['clamped']['truncation']['sup_error_estimate_m']:.1e} m")
    print(f"wrote {args.out}/ (fig2_paper.png, fig2_clamped.png, fig2_as_printed.png, frequencies.png, "
          "summary.json, summary.md)")
    return 0


def _simulate(args):

    from sim.simulate import DEFAULT_DT, DEFAULT_T  # scipy: only the verbs that compute load it

    spec = spec_from_args(args)
    dt = DEFAULT_DT if args.dt is None else _positive("dt", args.dt)
    T = DEFAULT_T if args.T is None else _positive("T", args.T)
    K = None if args.K is None else _load_gain(args.K, spec.n)
    out, csv_path = _simulate_targets(args)
    w_max = W_MAX if args.w_max is None else _positive("w-max", args.w_max)
    u_max = math.inf if args.u_max is None else args.u_max
    if math.isnan(u_max) or u_max <= 0:
        raise ParameterError("u-max", args.u_max, "actuator limit must be > 0 (m/s^2; inf for none)")
    kind, ic, amplitude, env, rod = plant_from_args(args)
    traj, record, status = _run_loop(spec, K, dt, T, w_max, u_max, kind, ic, amplitude, env, rod)
    record["u_max"] = None if math.isinf(u_max) else u_max
    record["status"] = status
    traj.extra = {"plant": np.array(json.dumps(record, sort_keys=True)), "status": np.array(status)}
    # both files are written under temporary names first, then renamed into place
    with atomic_paths(out, csv_path) as (tmp_npz, tmp_csv):
        traj.save_npz(tmp_npz)
        traj.save_csv(tmp_csv)
    _print_summary(args, spec, K, dt, T, u_max, kind, traj, record, status)
    diverged = status != "completed"
    if diverged:
        print(f"{status}: max |w_i| exceeded w_max = {w_max:g} m; the run stops there", file=sys.stderr)
    print(f"wrote {out} and {csv_path}")
    return 1 if diverged else 0


def _simulate_targets(args):
    """``--out`` and ``--csv`` checked (parent exists, not a directory, not another tool's file); their paths."""
    out = Path(args.out)
    csv_path = Path(args.csv) if args.csv else out.with_suffix(".csv")
    for name, pth in (("out", out), ("csv", csv_path)):
        if not pth.parent.is_dir():
            raise ParameterError(name, str(pth), "parent directory does not exist")
        if pth.is_dir():
            raise ParameterError(name, str(pth), "is a directory")
    if out.resolve() == csv_path.resolve():
        raise ParameterError("csv", str(csv_path), "must differ from --out")
    from sim.simulate import is_trajectory_csv, is_trajectory_npz  # scipy: only the verbs that compute load it
    check_file_target(out, is_trajectory_npz, "python -m sim simulate", overwrite=args.overwrite)
    check_file_target(csv_path, is_trajectory_csv, "python -m sim simulate", option="--csv", overwrite=args.overwrite)
    return out, csv_path


def _run_loop(spec, K, dt, T, w_max, u_max, kind, ic, amplitude, env, rod):
    """The run: ``(Trajectory, plant record, status)``, cut at the first step where some ``|w_i| > w_max``.

    The unsaturated linear loop is simulated exactly (ZOH, all steps at once); a saturating loop or
    the rod steps the plant's protocol.
    """

    from sim.simulate import Trajectory, simulate  # scipy: only the verbs that compute load it
    if kind == "linear" and math.isinf(u_max):
        make_plant("linear", spec, dt, initial_condition=ic, amplitude=amplitude, environment=env, rod=rod)
        x0 = None if (ic == "paper" and amplitude is None) else initial_state(spec, ic, amplitude)
        with np.errstate(over="ignore", invalid="ignore"):
            traj = simulate(spec, K, dt=dt, T=T, x0=x0)
        record = {"kind": "linear", "discretisation": "exact ZOH", "dt": dt, "initial_condition": ic,
                  "amplitude": amplitude}
        with np.errstate(invalid="ignore"):
            over = np.nonzero(~np.all(np.abs(traj.x[:, :spec.n]) <= w_max, axis=1))[0]
        status = "completed"
        if over.size:
            k = int(over[0])
            traj = Trajectory(t=traj.t[:k + 1], x=traj.x[:k + 1], u=traj.u[:k + 1], spec=spec)
            status = f"diverged at step {k}"
    else:
        # a saturating loop (either plant) or the rod: step the plant's protocol
        plant = make_plant(kind, spec, dt, initial_condition=ic, amplitude=amplitude, environment=env, rod=rod)
        steps = int(round(T / dt))
        X, U, status = closed_loop(plant, K, steps, w_max, u_max=u_max)
        traj = Trajectory(t=dt * np.arange(X.shape[0]), x=X, u=U, spec=spec)
        record = plant.record()
        if kind == "linear":
            record.update(initial_condition=ic, amplitude=amplitude)
    return traj, record, status


def _print_summary(args, spec, K, dt, T, u_max, kind, traj, record, status):
    """The run's one line: plant, loop, spectral radius of the linear ZOH loop, tip settling, max |u|, status."""

    from sim.simulate import finite_max_abs, settling, settling_text  # scipy: only the verbs that compute load it
    rho = None
    if K is not None:
        from sim.simulate import zoh  # scipy: only the verbs that compute load it
        A, B, _, _ = state_space(spec)
        Ad, Bd = zoh(A, B, dt)
        rho = float(np.abs(np.linalg.eigvals(Ad + Bd @ K)).max())
    w_peak = finite_max_abs(traj.x[:, :spec.n])
    diverged = status != "completed"
    unstable = (kind == "linear" and rho is not None and rho >= 1.0) or w_peak is None or diverged
    st = settling(traj.t, traj.w_tip, unstable=unstable)
    u_peak = None if unstable else finite_max_abs(traj.u)
    loop = "open loop" if K is None else (f"closed loop (K from {args.K}"
                                          + ("" if math.isinf(u_max) else f", |u| <= {u_max:g} m/s^2") + ")")
    rho_text = "" if rho is None else f", spectral radius of the linear ZOH loop {rho:.6f}"
    what = "linear beam" if kind == "linear" else (f"Cosserat rod (clamped-free, {record['elements']} elements, "
                                                    f"{record['substeps']} steps of {record['dt_internal'] * 1e3:.3g} "
                                                    "ms per period)")
    print(f"N={spec.n} bc={spec.bc} plant: {what}, {loop}, dt={dt:g} s, T={T:g} s{rho_text}: tip settling "
          f"{settling_text(st)} (last t with |w_tip| >= 5% of |w_tip(0)|), max |u| "
          f"{'n/a (unstable)' if u_peak is None else format(u_peak, '.3g') + ' m/s^2'}; {status}")


def _warm_cache():
    d = os.environ.get("NUMBA_CACHE_DIR") or str(numba_cache_dir())
    before = cache_files()
    print(f"numba cache of the Cosserat rod: {d} ({'warm' if before else 'cold'}, {before} kernels cached); "
          f"{'loading' if before else 'compiling (~80 s on two loaded cores)'} ...", flush=True)
    wall = warm_up()
    after = cache_files()
    print(f"rod kernels ready in {wall:.1f} s: {after} kernels cached ({after - before} new) in "
          f"{os.environ.get('NUMBA_CACHE_DIR', d)}")
    return 0


def _main(argv):
    args = build_parser().parse_args(argv)
    if args.verb == "validate":
        return _validate(args, argv)
    if args.verb == "warm-cache":
        return _warm_cache()
    return _simulate(args)


def main(argv=None) -> int:
    """Entry point; returns the exit status (0, or 2 on bad input)."""
    return run_main(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
