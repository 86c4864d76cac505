"""The synthesis CLI and the check verb."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from synthesis.__main__ import main
from synthesis.gains import read_gain_dir
from synthesis.report import REPORT_KEYS
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[1]
N = 6
FAST = ["--maxiter", "40", "--starts", "0"]


@pytest.fixture(scope="module")
def gain_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("gains") / "g6"
    assert main(["--n", str(N), "--out", str(out), "--quiet"] + FAST) == 0
    return out


def _copy(src, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def _check(d, capsys, *extra):
    rc = main(["check", str(d), *extra])
    return rc, capsys.readouterr().err


def test_writes_complete_directory(gain_dir):
    names = {p.name for p in gain_dir.iterdir()}
    assert {f"segment_{i:02d}.yaml" for i in range(1, N + 1)} <= names
    assert {"K.npz", "report.json", "convergence.png", "sigma.png", "poles.png"} <= names
    rep = json.loads((gain_dir / "report.json").read_text())
    for k in REPORT_KEYS:
        assert k in rep, k
    assert rep["method"] == "fault_tolerant" and rep["n"] == N and rep["rate_hz"] == 100.0
    assert rep["format_version"] == 2 and rep["fault_tolerance"]["required_ok"]
    # the report's labelled radii were compared with K.npz by the check; the history says what it holds
    assert set(rep["radii"]) >= {"nominal", "one_dead_fallback_rows", "one_dead_no_fallback_rows"}
    assert all("gamma_certified" not in h and "settling_cost_ratio" in h for h in rep["history"])
    assert rep["converged"] is False and "ITERATIONS REACHED LIMIT" in rep["message"]
    assert rep["spectral_radius_zoh"] < 1.0
    assert rep["gamma_certified"] >= rep["gamma_lower_bound"]
    assert rep["gamma_paper_plant"] >= rep["gamma_paper_plant_lower_bound"] == 1.0
    assert rep["max_abs_k"] <= rep["k_max"]
    # no temporary directory left beside it
    assert not [p for p in gain_dir.parent.iterdir() if p.name.startswith(".")]


def test_yaml_round_trip_bit_exact(gain_dir):
    gs = read_gain_dir(gain_dir, n=N)
    with np.load(gain_dir / "K.npz") as z:
        K = z["K"]
    np.testing.assert_array_equal(gs.K, K)
    for seg in gs.segments:
        i = seg.segment_index
        for s, j in enumerate((i - 2, i - 1, i)):
            if 0 <= j < N:
                assert seg.k_w[s] == K[i - 1, j] and seg.k_v[s] == K[i - 1, N + j]   # exact float equality


def test_check_ok(gain_dir, capsys):
    rc = main(["check", str(gain_dir), "--n", str(N), "--rate", "100", "--bc", "paper"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    # The labelled latency line (synthesis.latency), after the OK line.
    lines = out.strip().splitlines()
    assert ": OK  N=" in lines[0] and lines[1].startswith("  nominal loop, uniform command latency: ")
    assert "at 100 Hz (spectral radius" in lines[1]
    assert main(["check", str(gain_dir), "--no-latency"]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 1


def _edit_yaml(path, fn):
    doc = yaml.safe_load(path.read_text())
    key = next(iter(doc))
    fn(doc[key]["ros__parameters"])
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


@pytest.mark.parametrize("case, entry", [
    ("k_w", "k_w[1]"), ("nan", "k_v[1]"), ("band", "k_w[0]"), ("hash", "model_hash"), ("rate", "control_rate_hz"),
    ("gamma", "gamma_paper_plant"), ("n", "n_segments"),
])
def test_check_catches_corrupted_yaml(gain_dir, tmp_path, capsys, case, entry):
    d = _copy(gain_dir, tmp_path)
    f = d / ("segment_01.yaml" if case == "band" else "segment_03.yaml")

    def edit(p):
        if case == "k_w":
            p["k_w"][1] = p["k_w"][1] * (1 + 1e-15) + 1e-12
        elif case == "nan":
            p["k_v"][1] = float("nan")
        elif case == "band":
            p["k_w"][0] = 0.5               # segment 1 has no left neighbour
        elif case == "hash":
            p["model_hash"] = "sha256:" + "0" * 64
        elif case == "rate":
            p["control_rate_hz"] = 50.0
        elif case == "gamma":
            p["gamma_paper_plant"] = p["gamma_paper_plant"] * 1.01
        elif case == "n":
            p["n_segments"] = N + 1
    _edit_yaml(f, edit)
    rc, err = _check(d, capsys)
    assert rc == 2
    assert f.name in err and entry in err, err
    assert len(err.strip().splitlines()) == 1


def test_check_catches_corrupted_npz_and_report(gain_dir, tmp_path, capsys):
    d = _copy(gain_dir, tmp_path)
    with np.load(d / "K.npz") as z:
        K = z["K"].copy()
    K[0, 4] = 1.0                           # outside the tridiagonal band
    np.savez(d / "K.npz", K=K)
    rc, err = _check(d, capsys)
    assert rc == 2 and "K.npz" in err and "outside the tridiagonal band" in err

    d = _copy(gain_dir, tmp_path / "b")
    rep = json.loads((d / "report.json").read_text())
    rep["spectral_radius_zoh"] = 0.5
    (d / "report.json").write_text(json.dumps(rep))
    rc, err = _check(d, capsys)
    assert rc == 2 and "report.json" in err and "spectral_radius_zoh" in err

    d = _copy(gain_dir, tmp_path / "c")
    (d / "segment_04.yaml").unlink()
    rc, err = _check(d, capsys)
    assert rc == 2 and "segment_04.yaml" in err and "missing" in err

    rc, err = _check(gain_dir, capsys, "--n", "7")
    assert rc == 2 and "N=7" in err


@pytest.mark.parametrize("args, needle", [
    (["--n", "2"], "n=2"),
    (["--method", "bogus"], "bogus"),
    (["--k-max", "-1"], "k_max"),
    (["--k-max", "nan"], "k_max"),
    (["--weights", "x=1,q=2"], "weights"),
    (["--rate", "0"], "rate"),
    (["--bc", "free"], "free"),
    (["--n", "x"], "invalid int"),
])
def test_bad_input_exit_2_nothing_written(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    rc = main(["--out", str(out), "--quiet"] + FAST + args)
    err = capsys.readouterr().err
    assert rc == 2 and needle in err, err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_unwritable_dir(tmp_path, capsys):
    rc = main(["--n", str(N), "--out", str(tmp_path / "no" / "such" / "dir"), "--quiet"] + FAST)
    err = capsys.readouterr().err
    assert rc == 2 and "does not exist" in err


def test_refuses_unstable_at_rate_unless_forced(tmp_path, capsys):
    """A continuous design with large gains at a slow node rate is unstable sampled."""
    out = tmp_path / "g"
    args = ["--n", str(N), "--method", "nonsmooth", "--k-max", "100", "--rate", "2", "--out", str(out),
            "--quiet", "--no-figures"] + FAST
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2 and "unstable at 2 Hz" in err and "nothing written" in err
    assert "--rate" in err or "--damping" in err      # names where a stable design exists
    assert not out.exists()
    assert main(args + ["--force"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["spectral_radius_zoh"] >= 1.0 and rep["forced"] is True



def test_console_entry_point_exit_code(tmp_path):
    env = dict(os.environ, PYTHONPATH=child_pythonpath())
    p = subprocess.run([sys.executable, "-m", "synthesis", "check", str(tmp_path / "nothing")],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and "nothing: no such directory" in p.stderr
    (tmp_path / "file").write_text("")
    p = subprocess.run([sys.executable, "-m", "synthesis", "check", str(tmp_path / "file")],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and "file: is not a directory" in p.stderr
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("")
    p = subprocess.run([sys.executable, "-m", "synthesis", "check", str(tmp_path / "other")],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and p.stderr.strip().endswith(
        "other: is not a gain directory (no K.npz, no segment_NN.yaml)"), p.stderr


def test_check_n_out_of_range_and_argparse_errors(gain_dir, capsys):
    rc, err = _check(gain_dir, capsys, "--n", "-3")
    assert rc == 2 and "--n=-3: number of segments must be an integer >= 4" in err and "rows" not in err
    rc, err = _check(gain_dir, capsys, "--bc", "foo")       # a range error, not "differs from 'foo'"
    assert rc == 2 and "--bc='foo': must be one of paper | clamped" in err and "differs" not in err
    rc = main(["--n", "abc", "--out", "x"])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip() == ("error: python -m synthesis: argument --n: invalid int value: 'abc' "
                                       "(see python -m synthesis --help)")


DEFAULT_GAINS = ROOT / "ros2_ws/src/soft_arm/config/gains_n40"


def test_default_gains_pass_check(capsys):
    """The committed N = 40 demo gains re-certify, stable at 100 Hz."""
    rc, err = _check(DEFAULT_GAINS, capsys, "--n", "40", "--rate", "100", "--bc", "paper")
    assert rc == 0, err
    rep = json.loads((DEFAULT_GAINS / "report.json").read_text())
    assert rep["method"] == "fault_tolerant" and rep["spectral_radius_zoh"] < 1.0
    assert rep["format_version"] == 2 and rep["fault_tolerance"]["required_ok"]


def test_paper_method_through_cli(tmp_path, capsys):
    """--method alg2 dispatches to synthesis.paper.design; the result is certified like any other."""
    out = tmp_path / "a2"
    rc = main(["--n", str(N), "--method", "alg2", "--out", str(out), "--quiet", "--no-figures", "--force"])
    err = capsys.readouterr().err
    assert rc == 0, err
    rep = json.loads((out / "report.json").read_text())
    assert rep["method"] == "alg2" and rep["weights"] == "paper"
    assert rep["gamma_certified"] == rep["gamma_paper_plant"] >= 1.0
    assert rep["gamma_lmi"] is None or rep["gamma_lmi"] >= rep["gamma_certified"] * (1 - 1e-6)
    unstable = rep["spectral_radius_zoh"] >= 1.0
    assert unstable == (rep["settling_status"] == "unstable") and (rep["max_abs_u"] is None) == unstable
    rc, err = _check(out, capsys)
    assert rc == (2 if unstable else 0), err
    if unstable:                          # refused, forced or not, unless the user accepts it
        assert "unstable at 100 Hz" in err and "--allow-unstable" in err and len(err.strip().splitlines()) == 1
        rc, err = _check(out, capsys, "--allow-unstable")
        assert rc == 0, err


def test_time_limit_keeps_a_stable_iterate(tmp_path, capsys):
    out = tmp_path / "t"
    # N = 30 needs several seconds of search, far beyond the 0.5 s budget on any machine
    rc = main(["--n", "30", "--out", str(out), "--quiet", "--no-figures", "--time-limit", "0.5"])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert rep["options"]["stopped_by_time_limit"] is True
    assert rep["spectral_radius_zoh"] < 1.0
