"""Small promises of the spawner's command line, checked without starting a graph."""

import io
import os
import subprocess
import sys


from spawner import CONFIG, ROOT
from common.cli_errors import PipeSafe
from spawner.preflight import default_gains_dir
from spawner.settings import build_parser

SPAWN = ROOT / "scripts" / "spawn.py"


def test_every_flag_has_help_and_says_its_default():
    p = build_parser()
    for a in p._actions:
        if a.help == "==SUPPRESS==" or not a.option_strings or a.dest == "help":
            continue
        assert a.help, a.option_strings
        if a.default not in (None, False, [], "==SUPPRESS==") and not isinstance(a.default, bool):
            assert "default" in a.help or "(0:" in a.help, (a.option_strings, a.help)


def test_a_foxglove_address_not_on_this_machine_is_refused_before_anything_starts(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, str(SPAWN), "--n", "10", "--foxglove", "192.0.2.1:8765", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "--foxglove='192.0.2.1:8765'" in err[0], r.stderr
    assert "cannot listen on 192.0.2.1" in err[0]
    assert not out.exists()


def test_synthesized_gains_go_outside_the_source_tree():
    assert default_gains_dir(40) == CONFIG / "gains_n40"                 # shipped
    assert not (CONFIG / "gains_n13").exists()
    assert default_gains_dir(13) == ROOT / "out" / "gains_n13"


def test_stdout_survives_a_closed_pipe():
    r, w = os.pipe()
    os.close(r)
    stream = io.TextIOWrapper(io.FileIO(w, "w"), line_buffering=True)
    safe = PipeSafe(stream)
    safe.write("first line\n")            # the reader is gone: dropped, no BrokenPipeError
    safe.write("summary\n")
    safe.flush()
    stream.close()




def test_the_settings_are_checked_once_and_frozen(tmp_path):
    import dataclasses
    import pytest
    from common.errors import ParameterError
    from spawner.settings import read_settings
    s, spec = read_settings(["--n", "10", "--kill", "3@1.5", "--kill", "7@0", "--no-bag", "--out", str(tmp_path / "r")],
                            tty=True)
    assert spec.n == s.n == 10 and s.mode == "lockstep" and s.duration == 20.0 and s.out == tmp_path / "r"
    assert s.kills == ((1.5, 3), (0.0, 7)) and (s.command_timeout, s.neighbour_timeout) == (2.0, 1.0)
    assert s.plan is None and s.host is None and not s.bag and not s.records_here and s.progress
    assert s.plant["plant"] == "linear"
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.mode = "realtime"
    rt, _ = read_settings(["--n", "10", "--mode", "realtime", "--quiet"], tty=True)
    assert (rt.command_timeout, rt.neighbour_timeout) == (0.5, 0.4) and rt.records_here and not rt.progress
    with pytest.raises(ParameterError, match="--kill"):
        read_settings(["--n", "10", "--kill", "3@1", "--layout", "one-process"])


def test_the_rod_s_shear_modulus_becomes_a_simulator_parameter(tmp_path):
    import pytest
    from arm.node_params import SIMULATOR_PARAMS, validate
    from common.errors import ParameterError
    from spawner.settings import read_settings
    base = ["--n", "10", "--plant", "cosserat", "--initial-condition", "tip-load", "--no-bag", "--out",
            str(tmp_path / "r")]
    s, _ = read_settings([*base, "--shear-modulus", "2500"])
    assert s.plant["shear_modulus"] == 2500.0 and validate(SIMULATOR_PARAMS, "shear_modulus", 2500.0) == 2500.0
    s, _ = read_settings(base)
    assert s.plant["shear_modulus"] == 0.0                  # the node's default: E/3
    for bad in ("0", "-1", "nan"):
        with pytest.raises(ParameterError, match="shear-modulus"):
            read_settings([*base, "--shear-modulus", bad])
    r = subprocess.run([sys.executable, str(SPAWN), *base, "--shear-modulus", "-1"], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "shear-modulus" in err[0], r.stderr
    assert not (tmp_path / "r").exists()


def test_the_ros2_daemon_is_started_when_someone_watches_or_when_asked():
    from spawner.settings import daemon_wanted, read_settings
    base = ["--n", "4", "--skip-check"]
    # a run in a script or a test (stdout not a terminal) starts none unless asked
    assert read_settings(base + ["--duration", "5"], tty=False)[0].cli_daemon is False
    assert read_settings(base + ["--duration", "5"], tty=True)[0].cli_daemon is True       # make demo on a terminal
    assert read_settings(base + ["--duration", "0"], tty=False)[0].cli_daemon is True      # until stopped
    assert read_settings(base + ["--duration", "5", "--daemon"], tty=False)[0].cli_daemon is True
    assert read_settings(base + ["--duration", "0", "--no-daemon"], tty=True)[0].cli_daemon is False
    assert [daemon_wanted(None, d, tty) for d in (0.0, 20.0) for tty in (False, True)] == [True, True, False, True]
    assert "--no-daemon" in build_parser().format_help()
