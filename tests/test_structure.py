"""No function of the package code asks its reader to hold more than one screen in mind.

Package code is every module of the installed packages (pyproject.toml's ``packages.find``) and of
the ROS package ``ros2_ws/src/soft_arm``; tests and scripts are not package code. A function's
length is what fills the screen: its lines from ``def`` (decorators aside) to its last line, without
its docstring (the docstring is read once, as a contract, not held in mind with the code). A nested
function counts inside its parent, and on its own.
"""

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("arm", "common", "ros2lite", "rosio", "sim", "spawner", "synthesis", "ros2_ws/src/soft_arm/soft_arm")
LIMIT = 60

# Pure declarations, read entry by entry rather than held in mind as a whole (a command line's
# options, one add_argument after another). Keep it short: everything else is split at its seams.
DECLARATIONS = {
    "spawner/settings.py:build_parser",
}


def _modules():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT)
            if not {"build", "install", "log", "__pycache__"} & set(rel.parts):
                yield rel


def _docstring_lines(fn):
    first = fn.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        return set(range(first.lineno, first.end_lineno + 1))
    return set()


def function_lengths(source):
    """``(qualified name, lines)`` of every function in one module's source, methods as ``Class.method``."""
    out = []

    def visit(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                span = set(range(child.lineno, child.end_lineno + 1)) - _docstring_lines(child)
                out.append((prefix + child.name, len(span)))
                visit(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return out


def test_the_scan_sees_the_package_code():
    installed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    assert {name.rstrip("*") for name in installed["include"]} <= set(PACKAGES)
    modules = list(_modules())
    assert len(modules) > 50 and Path("synthesis/gains.py") in modules
    assert not any(m.parts[0] in ("tests", "scripts") for m in modules)


def test_the_measure_skips_the_docstring_only():
    body = "\n".join(f"    x{i} = {i}  # counted" for i in range(3))
    src = f'def f():\n    """Doc.\n\n    More doc.\n    """\n\n    # why\n{body}\n    return x0\n'
    assert function_lengths(src) == [("f", 7)]
    assert function_lengths("class C:\n    @staticmethod\n    def g():\n        pass\n") == [("C.g", 2)]


def _all_lengths():
    return {f"{rel}:{name}": n for rel in _modules() for name, n in function_lengths((ROOT / rel).read_text())}


def test_no_function_is_longer_than_a_screen():
    long = [f"{q}:{n}" for q, n in sorted(_all_lengths().items(), key=lambda kv: -kv[1])
            if n > LIMIT and q not in DECLARATIONS]
    assert not long, (f"functions over {LIMIT} lines without their docstring (split them at their seams): "
                      + ", ".join(long))


def test_every_exemption_is_still_needed():
    lengths = _all_lengths()
    stale = sorted(q for q in DECLARATIONS if lengths.get(q, 0) <= LIMIT)
    assert not stale, f"allow-listed but absent or within {LIMIT} code lines: {stale}"
