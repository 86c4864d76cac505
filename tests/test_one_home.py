"""Three concepts with one home each, checked on the source (the AST) of the packages and scripts/.

- "write to a temp path, then rename into place": ``common/atomic.py`` (no ``os.replace``,
  ``os.rename``, ``Path.rename`` or ``shutil.move`` elsewhere);
- a child's ``PYTHONPATH``: ``common.pythonpath.child_pythonpath`` (every value written into a
  ``PYTHONPATH`` entry is its call; in tests/ too: a test's child imports the checkout as the
  spawner's children do);
- BLAS threads: ``common/blas.py`` (no ``threadpool_limits`` call and no BLAS thread variable
  written elsewhere; reading one is fine).

docs/ARCHITECTURE.md, "One home per concept". The exceptions name their reason.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ["common", "sim", "arm", "synthesis", "rosio", "ros2lite", "spawner", "ros2_ws/src/soft_arm/soft_arm",
           "scripts"]
#: A test's child imports this checkout as the spawner's children do: the PYTHONPATH check reads tests/ too.
PYTHONPATH_SOURCES = SOURCES + ["tests"]
BLAS_VARS = {"OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"}

#: file -> why it may rename by hand
RENAME_EXCEPTIONS = {
    "common/atomic.py": "the home",
}
#: file -> why it may write a PYTHONPATH of its own
PYTHONPATH_EXCEPTIONS = {
    "tests/test_graph_crash.py": "puts the crash's sitecustomize before the path the spawner hands its children",
    "scripts/bench/bag_graph.py": "puts the benchmark's writer override before the caller's path; the spawner "
                                  "adds the package source and the project to its children",
}
#: file -> why it may set BLAS threads itself
BLAS_EXCEPTIONS = {"common/blas.py": "the home"}


def _files(sources=SOURCES):
    for d in sources:
        for p in sorted((ROOT / d).rglob("*.py")):
            if "build" not in p.relative_to(ROOT).parts:
                yield str(p.relative_to(ROOT)), ast.parse(p.read_text(), filename=str(p))


def _dotted(node) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return _dotted(node.value) + "." + node.attr
    return ""


def renames(tree) -> list:
    """Lines that move a file into place by hand."""
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute):
            name = _dotted(n.func)
            if name in ("os.replace", "os.rename", "shutil.move") or (n.func.attr in ("rename", "replace")
                                                                      and name.split(".")[0] not in ("os", "shutil")
                                                                      and len(n.args) == 1 and not n.keywords
                                                                      and _is_path_like(n.func.value)):
                out.append(n.lineno)
    return out


def _is_path_like(node) -> bool:
    """``Path(...)``, ``something.with_suffix(...)`` or ``tmp``-named objects: what ``.rename(target)`` is called on."""
    if isinstance(node, ast.Call):
        return _dotted(node.func).split(".")[-1] in ("Path", "with_suffix", "with_name")
    return isinstance(node, ast.Name) and "tmp" in node.id.lower()


def _is_child_pythonpath(value) -> bool:
    return isinstance(value, ast.Call) and _dotted(value.func).split(".")[-1] == "child_pythonpath"


def _env_writes(tree, names) -> list:
    """(line, value) of every entry ``names`` written: ``env[NAME] = v``, ``{NAME: v}``, ``dict(..., NAME=v)``."""
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Assign):
            for t in n.targets:
                if isinstance(t, ast.Subscript) and isinstance(t.slice, ast.Constant) and t.slice.value in names:
                    out.append((n.lineno, n.value))
        elif isinstance(n, ast.Dict):
            out += [(k.lineno, v) for k, v in zip(n.keys, n.values) if isinstance(k, ast.Constant) and k.value in names]
        elif isinstance(n, ast.Call):
            out += [(n.lineno, kw.value) for kw in n.keywords if kw.arg in names]
    return out


def pythonpath_writes(tree) -> list:
    return [line for line, v in _env_writes(tree, {"PYTHONPATH"}) if not _is_child_pythonpath(v)]


def blas_settings(tree) -> list:
    calls = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
             and _dotted(n.func).split(".")[-1] == "threadpool_limits"]
    return sorted(calls + [line for line, _ in _env_writes(tree, BLAS_VARS)])


def _found(check, exceptions, sources=SOURCES) -> list:
    return [f"{f}:{line}" for f, tree in _files(sources) if f not in exceptions for line in check(tree)]


def test_temp_then_rename_only_in_common_atomic():
    assert _found(renames, RENAME_EXCEPTIONS) == []


def test_every_pythonpath_is_child_pythonpath():
    assert _found(pythonpath_writes, PYTHONPATH_EXCEPTIONS, PYTHONPATH_SOURCES) == []


def test_blas_threads_only_in_common_blas():
    assert _found(blas_settings, BLAS_EXCEPTIONS) == []


def test_the_exceptions_still_need_their_exception():
    trees = dict(_files(PYTHONPATH_SOURCES))
    for exceptions, check in ((RENAME_EXCEPTIONS, renames), (PYTHONPATH_EXCEPTIONS, pythonpath_writes),
                              (BLAS_EXCEPTIONS, blas_settings)):
        for f in exceptions:
            assert f in trees and check(trees[f]), (f, "no longer does it: drop the exception")


def test_the_checks_can_fail():
    src = ast.parse("import os, shutil\nfrom pathlib import Path\n"
                    "os.replace(tmp, out)\n"
                    "Path(p).with_suffix('.tmp').rename(p)\n"
                    "tmp_file.rename(out)\n"
                    "text.replace('a', 'b')\n"
                    "shutil.move(a, b)\n"
                    "env['PYTHONPATH'] = str(ROOT)\n"
                    "env = dict(os.environ, PYTHONPATH=child_pythonpath())\n"
                    "e = {'PYTHONPATH': os.pathsep.join([a, b]), 'OMP_NUM_THREADS': '1'}\n"
                    "threadpool_limits(1)\n"
                    "os.environ.get('OPENBLAS_NUM_THREADS')\n")
    assert renames(src) == [3, 4, 5, 7]
    assert pythonpath_writes(src) == [8, 10]
    assert blas_settings(src) == [10, 11]
