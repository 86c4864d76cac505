"""``python -m sim validate`` and ``python -m sim simulate``: outputs and bad input (exit 2, nothing written)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.__main__ import main
from sim.params import ModelSpec
from sim.simulate import tip_settling_time
from sim.validation import _atomic_dir, format_frequency_table, frequency_table, observed_orders
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("val") / "report"
    rc = main(["validate", "--out", str(out), "--T", "4", "--dt", "0.02", "--modes", "1000"])
    assert rc == 0
    return out, json.loads((out / "summary.json").read_text())


def test_validate_writes_everything(report, capsys):
    out, s = report
    names = sorted(p.name for p in out.iterdir())
    assert names == [".softarm.json", "fig2_as_printed.png", "fig2_clamped.png", "fig2_paper.png", "frequencies.png",
                     "summary.json", "summary.md"]
    for n in names[1:]:
        assert (out / n).stat().st_size > 1000
    marker = json.loads((out / ".softarm.json").read_text())
    assert marker["tool"] == "python -m sim validate" and marker["entries"] == names[1:]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp dirs left
    md = (out / "summary.md").read_text()
    assert "| order 40->80 |" in md and "eq. (15)" in md
    assert s["n"] == 40 and s["T_s"] == 4.0
    assert set(s["fig2_vs_exact_cantilever"]) == {"paper", "clamped"}


def test_validate_numbers(report):
    _, s = report
    ft = s["frequency_table"]
    assert ft["ns"] == [10, 20, 40, 80, 160]
    i40 = ft["ns"].index(40)
    assert ft["paper"]["omega"][i40][0] == pytest.approx(0.0642, abs=5e-5)
    assert ft["clamped"]["omega"][i40][0] == pytest.approx(0.0938, abs=5e-5)
    assert ft["exact"][0] == pytest.approx(0.0938, abs=5e-5)
    orders = np.array(ft["clamped"]["order"])
    assert np.all((orders[1:, :3] > 1.9) & (orders[1:, :3] < 2.1))
    assert np.all(np.array(ft["paper"]["order_vs_pinned_sliding"])[1:] > 1.9)
    fv = s["fig2_vs_exact_cantilever"]
    assert fv["clamped"]["metrics"]["max_abs_error_m"] < fv["paper"]["metrics"]["max_abs_error_m"]
    cc = s["compatible_ic_convergence"]
    assert cc["clamped"]["max_abs_error_m"][-1] < 1e-3 and min(cc["clamped"]["order"][1:]) > 1.8
    assert cc["paper"]["max_abs_error_m"][-1] > 0.1
    e15 = s["eq15"]
    assert e15["cantilever_bc_residuals"]["w'(0)"] == pytest.approx(1.5 * np.pi)
    assert max(abs(v) for v in e15["pinned_sliding_bc_residuals"].values()) < 1e-12
    assert max(v for k, v in s["ivp_cross_check"].items() if k.endswith("_loop")) < 1e-8


def test_printed_table(report):
    _, s = report
    text = format_frequency_table(s["frequency_table"])
    assert "| exact | 0.093817 | 0.587940 | 1.646248 |" in text
    assert "| 40 | 0.064213 (-3.16e-01)" in text and "| 40 | 0.093767 (-5.28e-04)" in text


def test_frequency_table_and_orders_helper():
    t = frequency_table(ModelSpec().params, ns=(20, 40), n_modes=2)
    assert len(t["clamped"]["order"]) == 1 and len(t["clamped"]["order"][0]) == 2
    np.testing.assert_allclose(observed_orders(np.array([[4.0, 1.0], [1.0, 0.5]])), [[2.0, 1.0]])


def test_report_directory_replaced_atomically(tmp_path):
    out = tmp_path / "r"
    with _atomic_dir(out) as tmp:
        (tmp / "stale.json").write_text("old")
    with _atomic_dir(out) as tmp:
        (tmp / "summary.json").write_text("{}")
        assert (out / "stale.json").exists()          # the old report stays until the rename
    assert sorted(p.name for p in out.iterdir()) == [".softarm.json", "summary.json"]
    with pytest.raises(RuntimeError):
        with _atomic_dir(out) as tmp:
            (tmp / "half.json").write_text("{")
            raise RuntimeError("failed mid-way")
    assert sorted(p.name for p in out.iterdir()) == [".softarm.json", "summary.json"]   # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]         # no temp dirs left


BAD = [(["--n", "2"], "n=2"), (["--E", "-1"], "E=-1.0"), (["--damping", "-0.5"], "damping=-0.5"),
       (["--bc", "hinged"], "bc='hinged'"), (["--damping-model", "x"], "damping_model='x'"),
       (["--T", "-1"], "T=-1.0"), (["--dt", "0"], "dt=0.0"), (["--n", "abc"], "abc")]


@pytest.mark.parametrize("args,needle", BAD)
@pytest.mark.parametrize("verb", ["validate", "simulate"])
def test_bad_input_exit_2_one_line_nothing_written(tmp_path, capsys, verb, args, needle):
    out = tmp_path / ("o" if verb == "validate" else "o.npz")
    rc = _run(main, [verb, "--out", str(out)] + args)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and needle in err, err
    assert list(tmp_path.iterdir()) == []


def _run(fn, argv):
    try:
        return fn(argv)
    except SystemExit as e:  # argparse usage errors
        return e.code


def test_validate_refuses_damping(tmp_path, capsys):
    assert main(["validate", "--out", str(tmp_path / "o"), "--damping", "0.1"]) == 2
    assert "damping=0.1" in capsys.readouterr().err and list(tmp_path.iterdir()) == []


def test_real_process_exit_status(tmp_path):
    env = dict(os.environ, PYTHONPATH=child_pythonpath())
    p = subprocess.run([sys.executable, "-m", "sim", "validate", "--out", str(tmp_path / "o"), "--n", "2"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0 and "n=2" in p.stderr
    assert p.stdout == "" and list(tmp_path.iterdir()) == []


def test_simulate_open_and_closed_loop(tmp_path, capsys):
    n = 8
    assert main(["simulate", "--out", str(tmp_path / "open.npz"), "--n", str(n), "--T", "5"]) == 0
    assert "tip settling not settled within 5 s" in capsys.readouterr().out
    eye = np.eye(n)
    K = np.hstack([-0.5 * eye, -eye])
    np.savez(tmp_path / "K.npz", K=K)
    rc = main(["simulate", "--out", str(tmp_path / "cl.npz"), "--K", str(tmp_path / "K.npz"), "--n", str(n),
               "--bc", "clamped", "--dt", "0.02", "--T", "20"])
    assert rc == 0
    printed = capsys.readouterr().out
    with np.load(tmp_path / "cl.npz") as z:
        t, x, u = z["t"], z["x"], z["u"]
        assert str(z["model"]) == ModelSpec(n=n, bc="clamped").canonical()
    np.testing.assert_allclose(u, x @ K.T)
    ts = tip_settling_time(t, x[:, n - 1])
    assert 0 < ts < 20 and f"tip settling {ts:.2f} s" in printed
    data = np.loadtxt(tmp_path / "cl.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(data[:, 1:2 * n + 1], x)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["K.npz", "cl.csv", "cl.npz", "open.csv", "open.npz"]


@pytest.mark.parametrize("content,needle", [("shape", "shape (8, 8)"), ("nokey", "no array 'K'"),
                                            ("garbage", "not a readable"), ("missing", "no such file")])
def test_simulate_bad_gain_file(tmp_path, capsys, content, needle):
    kf = tmp_path / "K.npz"
    if content == "shape":
        np.savez(kf, K=np.zeros((8, 8)))
    elif content == "nokey":
        np.savez(kf, G=np.zeros((8, 16)))
    elif content == "garbage":
        kf.write_bytes(b"not an npz")
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = main(["simulate", "--out", str(tmp_path / "t.npz"), "--K", str(kf), "--n", "8"])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and err.count("\n") == 1 and err.startswith("error: K=")
    assert sorted(p.name for p in tmp_path.iterdir()) == before
