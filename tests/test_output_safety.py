"""What the commands may write over, and how they refuse: the output-target policy end to end.

Every directory-writing command leaves a marker (`.softarm.json`); a directory with anything
else in it is refused with one line naming the first foreign entry, and nothing is lost.
"""

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.atomic import atomic_dir, atomic_file
from common.errors import OutputExistsError
from common.outputs import MARKER, check_dir_target, check_file_target, target_state, write_marker
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _run(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=child_pythonpath())
    return subprocess.run([PY, *args], capture_output=True, text=True, cwd=cwd or ROOT, env=env, timeout=300)


def _one_line_error(r):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def test_target_states(tmp_path):
    assert target_state(tmp_path / "new", "t") == ("absent", None)
    (tmp_path / "empty").mkdir()
    assert target_state(tmp_path / "empty", "t") == ("empty", None)
    d = tmp_path / "d"
    d.mkdir()
    (d / "a.txt").write_text("x")
    assert target_state(d, "t") == ("foreign", "a.txt")
    write_marker(d, "t")
    assert target_state(d, "t") == ("own", None)
    assert target_state(d, "other")[0] == "foreign"
    (d / "b_user.txt").write_text("mine")       # added by the user after the tool wrote
    assert target_state(d, "t") == ("foreign", "b_user.txt")
    (d / MARKER).write_text("{not json")
    assert target_state(d, "t") == ("foreign", MARKER)


def test_check_dir_target_refuses_and_overwrite_allows(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "notes.txt").write_text("x")
    with pytest.raises(OutputExistsError, match="notes.txt"):
        check_dir_target(d, "t")
    assert check_dir_target(d, "t", overwrite=True) == "foreign"
    write_marker(d, "t")
    assert check_dir_target(d, "t") == "own"
    with pytest.raises(OutputExistsError, match="already holds a run"):
        check_dir_target(d, "t", replaceable=False)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputExistsError, match="not a directory"):
        check_dir_target(f, "t", overwrite=True)


def test_the_current_directory_is_never_replaced(tmp_path, monkeypatch):
    (tmp_path / "x").write_text("x")
    monkeypatch.chdir(tmp_path)
    for target in (".", str(tmp_path), str(tmp_path.parent)):
        with pytest.raises(OutputExistsError, match="current directory"):
            check_dir_target(target, "t", overwrite=True)


def test_file_target_only_replaces_own_output(tmp_path):
    f = tmp_path / "out.json"
    check_file_target(f, lambda p: False, "t")            # absent: fine
    f.write_text('{"tool": "bench"}')
    check_file_target(f, lambda p: json.loads(p.read_text())["tool"] == "bench", "t")
    with pytest.raises(OutputExistsError, match="not an output of t"):
        check_file_target(f, lambda p: json.loads(p.read_text())["tool"] == "other", "t")
    f.write_bytes(b"\xff\x00garbage")
    with pytest.raises(OutputExistsError):               # a parser that raises means: not ours
        check_file_target(f, lambda p: json.loads(p.read_text()), "t")
    check_file_target(f, lambda p: False, "t", overwrite=True)


def test_atomic_outputs_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_file(tmp_path / "f.bin", lambda fh: fh.write(b"x"))
        with atomic_dir(tmp_path / "d", tool="t") as tmp:
            (tmp / "a").write_text("a")
        assert stat.S_IMODE((tmp_path / "f.bin").stat().st_mode) == 0o644
        assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755
        os.umask(0o077)
        atomic_file(tmp_path / "g.bin", lambda fh: fh.write(b"x"))
        assert stat.S_IMODE((tmp_path / "g.bin").stat().st_mode) == 0o600
    finally:
        os.umask(old)
    assert json.loads((tmp_path / "d" / MARKER).read_text())["entries"] == ["a"]


def test_synthesis_keeps_a_users_file_and_replaces_its_own_output(tmp_path):
    d = tmp_path / "gains"
    d.mkdir()
    (d / "notes.txt").write_text("my notes")
    line = _one_line_error(_run("-m", "synthesis", "--n", "4", "--out", str(d), "--quiet", "--no-figures"))
    assert "notes.txt" in line and "--overwrite" in line
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt"] and (d / "notes.txt").read_text() == "my notes"
    r = _run("-m", "synthesis", "--n", "4", "--out", str(tmp_path / "g2"), "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    k1 = np.load(tmp_path / "g2" / "K.npz")["K"]
    r = _run("-m", "synthesis", "--n", "4", "--out", str(tmp_path / "g2"), "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr                     # its own output: replaced
    assert np.array_equal(np.load(tmp_path / "g2" / "K.npz")["K"], k1)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []   # no temp dirs left
    line = _one_line_error(_run("-m", "synthesis", "--n", "4", "--out", ".", "--quiet", "--overwrite",
                                cwd=tmp_path / "g2"))
    assert "current directory" in line
    assert (tmp_path / "g2" / "K.npz").exists()


def test_simulate_refuses_to_replace_a_foreign_file(tmp_path):
    f = tmp_path / "run.npz"
    f.write_text("a user's file")
    line = _one_line_error(_run("-m", "sim", "simulate", "--n", "4", "--T", "0.1", "--out", str(f)))
    assert "run.npz" in line and f.read_text() == "a user's file"
    g = tmp_path / "own.npz"
    for _ in range(2):                                     # its own output is replaced
        r = _run("-m", "sim", "simulate", "--n", "4", "--T", "0.1", "--out", str(g))
        assert r.returncode == 0, r.stderr


def test_check_rejects_a_zero_rate(tmp_path):
    r = _run("-m", "synthesis", "--n", "4", "--out", str(tmp_path / "g"), "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    for bad in ("0", "-5", "nan", "inf"):
        line = _one_line_error(_run("-m", "synthesis", "check", str(tmp_path / "g"), "--rate", bad))
        assert "--rate" in line and "differs" not in line
