"""The shared infrastructure package ``common``: the one home of what it holds, depending on
nothing else of the project."""

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("old", ["sim.errors", "sim.atomic", "sim.outputs", "ros2lite.bag"])
def test_the_removed_compatibility_names_are_gone(old):
    """Removed in 0.2.0 (CHANGELOG.md): one home per concept, no second name for it."""
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)


def test_common_imports_no_other_package_of_the_project():
    code = ("import sys\n"
            "import common, common.errors, common.atomic, common.outputs, common.envcheck, common.cli_errors\n"
            "import common.blas, common.pythonpath\n"
            "bad = sorted({m.split('.')[0] for m in sys.modules} & {'sim', 'arm', 'synthesis', 'spawner', "
            "'ros2lite', 'soft_arm', 'rclpy', 'numpy', 'yaml'})\n"
            "print(bad)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def _body_importing(code):
    def body(argv):
        exec(code, {})
        return 0
    return body


def test_run_main_reports_an_absent_module_as_the_set_up_step(capsys):
    """A module this Python does not have at all: one line naming it and `make venv`, exit 2."""
    from common.cli_errors import run_main
    rc = run_main(_body_importing("import softarm_no_such_module_xyz"), [])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "needs module 'softarm_no_such_module_xyz'" in err and "make venv" in err


@pytest.mark.parametrize("code, kind", [
    ("from numpy import no_such_name_xyz", ImportError),         # numpy is there; the name is not
    ("import numpy.no_such_submodule_xyz", ModuleNotFoundError),  # numpy is there; the submodule is not
    ("import common.no_such_module_xyz", ModuleNotFoundError),    # a module of the project that is not
])
def test_run_main_lets_any_other_import_error_crash(capsys, code, kind):
    """Only a really absent module is the environment's fault; anything else propagates (traceback,
    exit status 1 from the interpreter), and nothing is printed as if numpy were missing."""
    from common.cli_errors import run_main
    with pytest.raises(kind) as info:
        run_main(_body_importing(code), [])
    assert "no_such" in str(info.value)
    assert "needs module" not in capsys.readouterr().err


def test_an_import_error_in_a_command_is_a_crash_with_its_traceback(tmp_path):
    """The same through a real interpreter: exit status 1 and the traceback on stderr."""
    code = ("import sys\nfrom common.cli_errors import run_main\n"
            "def body(argv):\n    from numpy import no_such_name_xyz\n"
            "sys.exit(run_main(body, []))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "Traceback" in r.stderr and "no_such_name_xyz" in r.stderr, r.stderr
    assert "needs module" not in r.stderr


def test_atomic_file_mode_and_no_temp_left(tmp_path):
    from common.atomic import atomic_file
    f = atomic_file(tmp_path / "key.pem", lambda fh: fh.write(b"secret"), mode=0o600, fsync=True)
    assert f.read_bytes() == b"secret" and (f.stat().st_mode & 0o777) == 0o600
    with pytest.raises(RuntimeError):
        atomic_file(f, lambda fh: (fh.write(b"half"), (_ for _ in ()).throw(RuntimeError("boom"))))
    assert f.read_bytes() == b"secret" and sorted(p.name for p in tmp_path.iterdir()) == ["key.pem"]


def test_atomic_paths_renames_all_or_none(tmp_path):
    from common.atomic import atomic_paths
    a, b = tmp_path / "run.npz", tmp_path / "run.csv"
    a.write_text("old a")
    with pytest.raises(RuntimeError):
        with atomic_paths(a, b) as (ta, tb):
            ta.write_text("new a")
            raise RuntimeError("the second file failed")
    assert a.read_text() == "old a" and not b.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]
    with atomic_paths(a, b) as (ta, tb):
        ta.write_text("new a")
        tb.write_text("new b")
        assert not b.exists()                     # nothing in place before both are written
    assert a.read_text() == "new a" and b.read_text() == "new b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv", "run.npz"]


def test_atomic_dir_mode_and_discard_dir(tmp_path):
    from common.atomic import atomic_dir, discard_dir
    out = tmp_path / "certs"
    out.mkdir()
    with atomic_dir(out, mode=0o700) as d:
        (d / "x").write_text("1")
    assert (out.stat().st_mode & 0o777) == 0o700 and (out / "x").read_text() == "1"
    discard_dir(out)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OSError):
        discard_dir(out)                           # gone: an error, and no temp directory left
    assert list(tmp_path.iterdir()) == []
