"""Every CLI of the project words a usage error the same way (``common.cli_errors.usage_error``): one line
``error: PROG: MESSAGE (see PROG --help)``, exit status 2, nothing on stdout; the project's ``ros2``
keeps ros2cli's usage block before its line, and ends it with the same pointer."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.cli_errors import ArgumentParser, see_help, usage_error
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[1]


def _run(*argv):
    env = dict(os.environ, ROS2LITE_NO_DELEGATE="1")
    env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
    return subprocess.run([sys.executable, *argv], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("argv,line", [
    (["scripts/spawn.py", "--nonsense"], "error: spawn.py: unrecognized arguments: --nonsense (see spawn.py --help)"),
    (["scripts/spawn.py", "--n", "abc"],
     "error: spawn.py: argument --n: invalid int value: 'abc' (see spawn.py --help)"),
    (["-m", "sim", "nonsense"], "error: python -m sim: argument command: invalid choice: 'nonsense' (choose from "
                                "'validate', 'warm-cache', 'simulate') (see python -m sim --help)"),
    (["-m", "sim", "simulate", "--n", "x"], "error: python -m sim simulate: argument --n: invalid int value: 'x' "
                                            "(see python -m sim simulate --help)"),
    (["-m", "synthesis", "--n", "abc"], "error: python -m synthesis: argument --n: invalid int value: 'abc' "
                                        "(see python -m synthesis --help)"),
    (["-m", "synthesis", "check"], "error: python -m synthesis check: the following arguments are required: dir "
                                   "(see python -m synthesis check --help)"),
])
def test_usage_errors_are_one_line_with_the_same_pointer(argv, line):
    r = _run(*argv)
    assert (r.returncode, r.stdout, r.stderr) == (2, "", line + "\n")


def test_ros2_usage_errors_name_the_command_and_point_to_help():
    r = _run("-m", "ros2lite", "param", "nonsense")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("usage: ros2 param ")             # ros2cli's usage block first
    assert r.stderr.splitlines()[-1] == ("ros2 param: error: argument command: invalid choice: 'nonsense' (choose "
                                         "from 'list', 'get', 'set', 'describe', 'dump') (see ros2 param --help)")
    r = _run("-m", "ros2lite", "topic", "echo")
    assert r.returncode == 2
    assert r.stderr.splitlines()[-1].endswith("required: topic_name (see ros2 topic echo --help)")


def test_the_wording_has_one_home(capsys):
    assert usage_error("p", "m") == "p: m " + see_help("p") == "p: m (see p --help)"
    p = ArgumentParser(prog="tool")
    p.add_argument("--x", type=int)
    with pytest.raises(SystemExit) as e:
        p.parse_args(["--x", "y"])
    assert e.value.code == 2
    assert capsys.readouterr().err == "error: tool: argument --x: invalid int value: 'y' (see tool --help)\n"


@pytest.mark.parametrize("verb", [
    ["-m", "sim", "simulate", "--n", "4", "--T", "0.2", "--out", "{out}/run.npz"],
    ["-m", "synthesis", "--n", "4", "--out", "{out}/gains", "--quiet"],
])
def test_a_command_whose_reader_left_finishes_its_files_quietly(tmp_path, verb):
    # `COMMAND | head -0`: the reader is gone before the first line; the command still writes its
    # outputs, says nothing about the pipe and exits as it would have
    argv = [a.format(out=tmp_path) for a in verb]
    env = dict(os.environ, PYTHONPATH=child_pythonpath())
    p = subprocess.Popen([sys.executable, *argv], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    p.stdout.close()
    err = p.stderr.read()
    assert p.wait(timeout=120) == 0, err
    assert "pipe" not in err.lower() and "error" not in err.lower(), err
    assert (tmp_path / "run.npz").exists() or (tmp_path / "gains" / "K.npz").exists()


def _undocumented_defaults(parser, name=""):
    """(command, option) of every option without help, or with a default its help does not state."""
    import argparse
    out = []
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for verb, sub in a.choices.items():
                out += _undocumented_defaults(sub, f"{name} {verb}".strip())
            continue
        if a.help == argparse.SUPPRESS or not a.option_strings or a.dest == "help":
            continue
        if not a.help:
            out.append((name, a.option_strings[0], "no help"))
        elif (a.default not in (None, False, [], argparse.SUPPRESS) and not isinstance(a.default, bool)
              and "default" not in a.help and "(0:" not in a.help):
            out.append((name, a.option_strings[0], f"default {a.default!r} not stated"))
    return out


def test_every_option_of_the_offline_tools_has_help_and_states_its_default():
    """What the spawner's own test asks of its flags (tests/test_spawner_cli_small.py), for synthesis,
    synthesis check and sim (every verb); the check finds a flag that hides its default."""
    from sim.__main__ import build_parser as sim_parser
    from synthesis.__main__ import check_parser, design_parser
    for prog, parser in (("synthesis", design_parser()), ("synthesis check", check_parser()), ("sim", sim_parser())):
        assert _undocumented_defaults(parser, prog) == [], prog
    p = ArgumentParser(prog="tool")
    p.add_argument("--x", type=int, default=3, help="an x")
    p.add_argument("--y")
    assert _undocumented_defaults(p, "tool") == [("tool", "--x", "default 3 not stated"), ("tool", "--y", "no help")]
