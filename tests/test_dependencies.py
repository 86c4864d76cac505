"""The dependency table of docs/ARCHITECTURE.md, enforced on every import of the code base.

Every ``import`` statement is read from the source (the AST), function-local ones included, so a
cycle cannot hide inside a function. Two kinds of checks:

- per package, the imports the table forbids (project packages above it, ROS, heavy libraries);
- no import cycle between the project's modules (a module-level graph over all packages).

A function-local import is allowed (for a heavy optional dependency, or to keep ``import X``
light), but it counts like any other import here, and one of a project module says why on its line.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODE_PKG = ROOT / "ros2_ws" / "src" / "soft_arm"

#: package -> its source directory
PACKAGES = {
    "common": ROOT / "common",
    "sim": ROOT / "sim",
    "arm": ROOT / "arm",
    "synthesis": ROOT / "synthesis",
    "rosio": ROOT / "rosio",
    "ros2lite": ROOT / "ros2lite",
    "spawner": ROOT / "spawner",
    "soft_arm": NODE_PKG / "soft_arm",
}

#: ROS client libraries and generated message packages
ROS = {"rclpy", "rcl_interfaces", "std_msgs", "sensor_msgs", "geometry_msgs", "visualization_msgs",
       "diagnostic_msgs", "builtin_interfaces", "rosgraph_msgs", "std_srvs", "rmw", "rosidl_runtime_py",
       "action_msgs", "ament_index_python"}
PROJECT = set(PACKAGES)
#: modules of tests/ and scripts/: the packages never import them (shared code lives in a package)
TEST_ONLY = {"graph_fixtures", "netns_hosts", "foxglove_layout", "conftest", "spawn", "tests", "scripts"}

#: package -> top-level names it never imports (docs/ARCHITECTURE.md, "Dependencies point one way")
FORBIDDEN = {
    "common": (PROJECT - {"common"}) | ROS | {"numpy", "scipy", "cvxpy", "yaml", "matplotlib"},
    "sim": {"synthesis", "arm", "rosio", "ros2lite", "spawner", "soft_arm", "cvxpy"} | ROS,
    "arm": {"synthesis", "rosio", "ros2lite", "spawner", "soft_arm", "scipy", "cvxpy", "matplotlib"} | ROS,
    "synthesis": {"rosio", "ros2lite", "spawner", "soft_arm"} | ROS,
    "rosio": {"sim", "arm", "synthesis", "ros2lite", "spawner", "soft_arm"},
    "ros2lite": {"sim", "synthesis", "spawner"},
    "soft_arm": {"spawner", "ros2lite", "cvxpy"},
    "spawner": set(),
}


def _modules():
    """(dotted module name, path) of every module of the project's packages."""
    for pkg, d in PACKAGES.items():
        for path in sorted(d.rglob("*.py")):
            if "build" in path.relative_to(d).parts:
                continue
            rel = path.relative_to(d.parent).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), path


def _imports(mod: str, path: Path):
    """(imported dotted name, line, at module level?) of every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top_level = {id(n) for n in tree.body}
    # An import under `if TYPE_CHECKING:` or try/except at module level is still module level.
    for n in tree.body:
        if isinstance(n, (ast.If, ast.Try)):
            top_level |= {id(c) for c in ast.walk(n)}
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno, id(node) in top_level
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            yield target, node.lineno, id(node) in top_level
            # `from pkg import submodule` imports the submodule
            for a in node.names:
                yield f"{target}.{a.name}", node.lineno, id(node) in top_level


MODULES = dict(_modules())


def _resolve(name: str):
    """The project module an imported name refers to (the longest known prefix), or None."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        cand = ".".join(parts[:k])
        if cand in MODULES:
            return cand
    return None


def test_the_walk_finds_every_package():
    for pkg in PACKAGES:
        assert pkg in MODULES, pkg
    assert len(MODULES) > 80


@pytest.mark.parametrize("pkg", sorted(PACKAGES))
def test_no_package_imports_what_the_table_forbids(pkg):
    bad = []
    for mod, path in MODULES.items():
        if mod.split(".")[0] != pkg:
            continue
        for name, line, _ in _imports(mod, path):
            top = name.split(".")[0]
            if top in FORBIDDEN[pkg] or top in TEST_ONLY:
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports {name}")
    assert not bad, "\n".join(sorted(set(bad)))


def _may_import() -> dict:
    """Row of the table (``common``, ``sim``, ..., ``soft_arm``, ``soft_arm.foxglove_bridge``) -> the
    project names its "may import" column allows, read from docs/ARCHITECTURE.md itself; None for
    "everything"."""
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    table = text[text.index("## Dependencies point one way"):].split("\n\n")[1]
    out = {}
    for row in table.splitlines()[2:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        key = cells[0].split("`")[1].rstrip("/")
        key = {"ros2_ws/src/soft_arm": "soft_arm"}.get(key, key)
        allowed = cells[1]
        out[key] = None if allowed.startswith("everything") else set(re.findall(
            r"(?<![\w.])(?:common|sim|arm|synthesis|rosio|ros2lite|spawner|soft_arm)(?:\.\w+)*", allowed))
    return out


def _row_of(mod: str, rows: dict) -> str:
    """The table row that governs ``mod``: its own (``soft_arm.foxglove_bridge``) or its package's."""
    return mod if mod in rows else mod.split(".")[0]


def _outside_the_table(mod: str, target: str, rows: dict) -> bool:
    allowed = rows[_row_of(mod, rows)]
    if allowed is None or target.split(".")[0] == mod.split(".")[0]:
        return False
    # a name the row allows, a module inside one, or the package that holds one (``from rosio import interfaces``)
    return not any(target == a or target.startswith(a + ".") or a.startswith(target + ".") for a in allowed)


def test_every_import_between_packages_is_one_the_table_allows():
    """The "may import" column of docs/ARCHITECTURE.md, read from the document: an import of another
    project package (function-local ones included) that the row of its package does not name fails."""
    rows = _may_import()
    assert set(PACKAGES) <= set(rows) and "soft_arm.foxglove_bridge" in rows, sorted(rows)
    assert rows["arm"] == {"common.errors", "sim.params", "sim.stepper"}, rows["arm"]
    bad = []
    for mod, path in MODULES.items():
        for name, line, _ in _imports(mod, path):
            t = _resolve(name)
            if t is not None and _outside_the_table(mod, t, rows):
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports {t} (row {_row_of(mod, rows)})")
    assert not bad, "\n".join(sorted(set(bad)))


def test_the_table_check_can_fail():
    rows = {"arm": {"common.errors", "sim.params"}, "soft_arm": {"arm", "rosio.writer"},
            "soft_arm.foxglove_bridge": {"arm", "rosio.cdr"}, "spawner": None}
    assert _outside_the_table("arm.segment", "sim.beam", rows)
    assert not _outside_the_table("arm.segment", "sim.params", rows) and not _outside_the_table("arm.a", "arm.b", rows)
    assert _outside_the_table("soft_arm.foxglove_bridge", "rosio.writer", rows)
    assert not _outside_the_table("soft_arm.recorder", "rosio.writer", rows)
    assert not _outside_the_table("soft_arm.recorder", "rosio", rows)       # the package that holds it
    assert not _outside_the_table("spawner.main", "synthesis.api", rows)


def test_rosio_imports_rclpy_only_inside_functions():
    bad = [f"{p.relative_to(ROOT)}:{line}: {name}" for m, p in MODULES.items() if m.startswith("rosio")
           for name, line, top in _imports(m, p) if name.split(".")[0] in ROS and top]
    assert not bad, "\n".join(bad)


#: rosio module -> the rosio modules it may import (docs/ARCHITECTURE.md, "Dependencies point one
#: way"): the records, the metadata and the CDR sizing below the writer and the recovery, the
#: command on top; nothing imports the command.
ROSIO_LAYERS = {
    "rosio.interfaces": set(),
    "rosio.cdr": {"rosio.interfaces"},
    "rosio.mcap_records": set(),
    "rosio.metadata": set(),
    "rosio.writer": {"rosio.interfaces", "rosio.cdr", "rosio.mcap_records", "rosio.metadata"},
    "rosio.reindex": {"rosio.mcap_records", "rosio.metadata"},
    "rosio.bag": {"rosio.reindex"},
}


def test_rosio_modules_are_layered_as_the_table_says():
    rosio = {m for m in MODULES if m.startswith("rosio.")}
    assert rosio == set(ROSIO_LAYERS), sorted(rosio ^ set(ROSIO_LAYERS))
    bad = []
    for mod in sorted(rosio):
        for name, line, _ in _imports(mod, MODULES[mod]):
            t = _resolve(name)
            if t is not None and t.startswith("rosio.") and t != mod and t not in ROSIO_LAYERS[mod]:
                bad.append(f"{MODULES[mod].relative_to(ROOT)}:{line}: imports {t}")
    assert not bad, "\n".join(sorted(set(bad)))


#: synthesis pipeline module -> the pipeline modules it may import (docs/ARCHITECTURE.md, "Dependencies
#: point one way"): defaults, then objectives, design and evaluation, then the run and the check verb,
#: the public API and the command on top. The other synthesis modules (plant, norms, LMI steps,
#: designs, scenarios, gains, report) import none of them.
SYNTHESIS_PIPELINE = {
    "synthesis.defaults": set(),
    "synthesis.objective": {"synthesis.defaults"},
    "synthesis.design": {"synthesis.defaults", "synthesis.objective"},
    "synthesis.evaluation": {"synthesis.defaults", "synthesis.objective"},
    "synthesis.run": {"synthesis.defaults", "synthesis.design", "synthesis.evaluation"},
    "synthesis.check": {"synthesis.evaluation", "synthesis.objective"},
    "synthesis.api": {"synthesis.defaults", "synthesis.objective", "synthesis.design", "synthesis.evaluation",
                      "synthesis.run", "synthesis.check"},
    "synthesis.__main__": {"synthesis.defaults", "synthesis.run", "synthesis.check"},
}


def test_synthesis_pipeline_is_layered_as_the_table_says():
    assert set(SYNTHESIS_PIPELINE) <= set(MODULES), sorted(set(SYNTHESIS_PIPELINE) - set(MODULES))
    bad = []
    for mod in sorted(m for m in MODULES if m.startswith("synthesis.")):
        allowed = SYNTHESIS_PIPELINE.get(mod, set())
        for name, line, _ in _imports(mod, MODULES[mod]):
            t = _resolve(name)
            if t in SYNTHESIS_PIPELINE and t != mod and t not in allowed:
                bad.append(f"{MODULES[mod].relative_to(ROOT)}:{line}: imports {t}")
    assert not bad, "\n".join(sorted(set(bad)))


#: The spawner's steps of a run, lowest first (docs/ARCHITECTURE.md, code map): each imports only
#: steps before it; ``spawner.main`` (``main``) is on top and nothing in the package imports it.
SPAWNER_STEPS = ["spawner.settings", "spawner.preflight", "spawner.processes", "spawner.finish", "spawner.runloop",
                 "spawner.main"]


def test_spawner_steps_import_only_the_steps_before_them():
    bad = []
    for k, mod in enumerate(SPAWNER_STEPS):
        later = set(SPAWNER_STEPS[k + 1:])
        for name, line, _ in _imports(mod, MODULES[mod]):
            if _resolve(name) in later:
                bad.append(f"{MODULES[mod].relative_to(ROOT)}:{line}: imports {_resolve(name)}")
    users = [m for m, p in MODULES.items() if m.startswith("spawner.") and m != "spawner.harness"
             and any(_resolve(n) == "spawner.main" for n, _, _ in _imports(m, p))]
    assert not bad and not users, "\n".join(sorted(set(bad))) + f"\nimport spawner.main: {users}"


def test_synthesis_gains_and_structure_import_only_numpy_and_yaml():
    """What a node loads to read its gains: no scipy, cvxpy or control (module-level imports, transitively)."""
    import sys
    for start in ("synthesis.gains", "synthesis.structure"):
        seen, todo, third = set(), [start], set()
        while todo:
            m = todo.pop()
            if m in seen:
                continue
            seen.add(m)
            for name, _, top in _imports(m, MODULES[m]):
                if not top:
                    continue
                t = _resolve(name)
                if t is not None:
                    todo.append(t)
                    # importing pkg.sub runs pkg/__init__ first
                    todo.extend(p for p in (".".join(t.split(".")[:k]) for k in range(1, t.count(".") + 1))
                                if p in MODULES)
                elif name.split(".")[0] not in sys.stdlib_module_names and name.split(".")[0] != "__future__":
                    third.add(name.split(".")[0])
        assert third <= {"numpy", "yaml"}, (start, sorted(third), sorted(seen))


def _graph():
    g = {m: set() for m in MODULES}
    for mod, path in MODULES.items():
        for name, _, _ in _imports(mod, path):
            t = _resolve(name)
            if t is None or t == mod:
                continue
            # Importing a package's submodule runs the package's __init__ first, but the
            # package's own __init__ importing its submodules is not a dependency of the
            # submodule on the package: only the named target counts.
            g[mod].add(t)
    return g


def _cycles(g):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    import sys
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 10000))
    try:
        for v in sorted(g):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(old)
    return out


def _without_package_inits(g):
    """The graph without the edges from a package's ``__init__`` to its own submodules.

    ``pkg/__init__.py`` re-exporting ``pkg.sub`` while ``pkg.sub`` imports ``pkg.other`` is not a
    cycle a reader has to hold in mind: the edge from a package to its children is structural.
    """
    return {m: {t for t in ts if not (MODULES[m].name == "__init__.py" and t.startswith(m + "."))}
            for m, ts in g.items()}


def test_no_import_cycle_between_modules():
    cycles = _cycles(_without_package_inits(_graph()))
    assert not cycles, "import cycles (function-local imports included):\n" + "\n".join(
        " <-> ".join(c) for c in cycles)


def test_package_dependencies_point_one_way():
    g = _without_package_inits(_graph())
    pg = {p: set() for p in PACKAGES}
    for m, ts in g.items():
        for t in ts:
            a, b = m.split(".")[0], t.split(".")[0]
            if a != b:
                pg[a].add(b)
    cycles = _cycles(pg)
    assert not cycles, cycles


#: Ways a file reaches another by path: a ``sys.path`` edit, or loading a file as a module.
_REACH = ("sys.path", "spec_from_file_location", "SourceFileLoader", "run_path", "import_module")
#: test module -> the script it loads by path, and why that script is not package code.
SCRIPT_LOADS = {
    "tests/test_docs.py": "scripts/make_docs.py: the test checks the `make docs` command itself (its quote list, "
                          "its listing elision, the tables it writes)",
    "tests/test_synthesis_scenarios.py": "scripts/fault_tolerance_table.py: the test checks the table command's own "
                                         "wording (three-state settling in its rows)",
}


def _reaches_into(path: Path, other: str) -> list:
    """Line numbers of ``path`` that reach into the directory ``other`` by path (:data:`_REACH`)."""
    marks = (f'"{other}"', f"'{other}'", f'"{other}/', f"'{other}/")
    return [no for no, line in enumerate(path.read_text().splitlines(), 1)
            if any(r in line for r in _REACH) and any(m in line for m in marks)]


def test_tests_and_scripts_share_code_only_through_the_packages():
    """No ``sys.path`` edit or load by path reaches into tests/ from scripts/ (bench/ included), or
    into scripts/ from tests/, except the loads :data:`SCRIPT_LOADS` names with their reason."""
    bad = []
    for d, other in (("scripts", "tests"), ("tests", "scripts")):
        for path in sorted((ROOT / d).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            if rel in SCRIPT_LOADS and other == "scripts":
                continue
            bad += [f"{rel}:{no}" for no in _reaches_into(path, other)]
    assert not bad, bad
    for test, why in SCRIPT_LOADS.items():
        script = why.split(":")[0]
        assert (ROOT / script).is_file() and _reaches_into(ROOT / test, "scripts"), (test, script)


def test_the_reach_check_sees_a_script_loaded_by_path(tmp_path):
    src = tmp_path / "t.py"
    q = '"'     # the quotes are put together here, so that this file does not match itself
    src.write_text('import importlib.util\n'
                   f'spec = importlib.util.spec_from_file_location("m", ROOT / {q}scripts{q} / "bench" / "x.py")\n'
                   f'sys.path.insert(0, {q}tests/")\n')
    assert _reaches_into(src, "scripts") == [2] and _reaches_into(src, "tests") == [3]


def _uncommented_local_imports(mod: str, path: Path) -> list:
    """Line numbers of the function-local imports in ``path`` that do not say why they are local.

    An import says why with a comment on its line, or one comment for a run of imports on
    consecutive lines (on one of them, or on the line just above the run).
    """
    src = path.read_text()
    lines = src.splitlines()
    out = []
    for fn in ast.walk(ast.parse(src, filename=str(path))):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        runs = []
        for n in sorted((n for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))),
                        key=lambda n: n.lineno):
            if runs and n.lineno == runs[-1][-1].end_lineno + 1:
                runs[-1].append(n)
            else:
                runs.append([n])
        for run in runs:
            first, last = run[0].lineno, run[-1].end_lineno
            above = lines[first - 2].strip() if first >= 2 else ""
            if "#" not in "\n".join(lines[first - 1:last]) and not above.startswith("#"):
                out += [n.lineno for n in run]
    return sorted(set(out))


def test_a_function_local_import_says_why():
    """Imports are at module level; one inside a function says why on its line (the heavy or
    optional dependency it keeps out of ``import X``: cvxpy, matplotlib, rclpy, cryptography, ...)."""
    bad = [f"{p.relative_to(ROOT)}:{line}" for m, p in MODULES.items() for line in _uncommented_local_imports(m, p)]
    assert not bad, "function-local imports without a comment saying why:\n" + "\n".join(bad)


def test_the_comment_check_sees_an_uncommented_local_import(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import os\n\ndef f():\n    from sim import params\n    import json\n\n"
                   "def g():\n    from sim import beam  # scipy: kept out of import m\n    import scipy.linalg\n\n"
                   "def h():\n    # matplotlib: only to draw\n    import matplotlib\n    import matplotlib.pyplot\n"
                   "    x = 1\n    import yaml\n")
    assert _uncommented_local_imports("pkg.m", src) == [4, 5, 16]


def _misnamed(test: Path) -> str | None:
    """Why ``tests/test_<pkg>_<name>...py`` is not named after what it tests, or None.

    It imports nothing of the package ``<pkg>`` its name starts with, or ``<pkg>.<name>`` is a
    module that it does not import (function-local imports count; ``import_module`` strings too).
    """
    words = test.stem.split("_")[1:]
    if not words or words[0] not in PACKAGES:
        return None
    pkg = words[0]
    tree = ast.parse(test.read_text())
    names = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            names |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom) and n.module and not n.level:
            names |= {n.module} | {f"{n.module}.{a.name}" for a in n.names}
        elif isinstance(n, ast.Constant) and isinstance(n.value, str) and re.fullmatch(r"[\w.]+", n.value):
            names.add(n.value)
    if not any(x == pkg or x.startswith(pkg + ".") for x in names):
        return f"imports nothing of {pkg}"
    for k in range(len(words), 1, -1):      # the longest module the name spells: test_sim_rod_check -> sim.rod_check
        mod = f"{pkg}.{'_'.join(words[1:k])}"
        if mod in MODULES:
            return None if any(x == mod or x.startswith(mod + ".") for x in names) else f"does not import {mod}"
    return None


def test_a_test_named_after_a_package_tests_it():
    bad = {p.name: why for p in sorted((ROOT / "tests").glob("test_*.py")) if (why := _misnamed(p))}
    assert not bad, bad


def test_the_name_check_can_fail(tmp_path):
    cases = {"test_arm_stepper.py": "from sim.stepper import BeamStepper\n",
             "test_rosio_bag.py": "def t():\n    from rosio.writer import BagWriter\n",
             "test_rosio_writer_x.py": "def t():\n    from rosio.writer import BagWriter\n",
             "test_sim_cli.py": "from sim.__main__ import main\n",
             "test_graph_x.py": "import os\n"}
    for name, src in cases.items():
        (tmp_path / name).write_text(src)
    assert {n: _misnamed(tmp_path / n) for n in cases} == {
        "test_arm_stepper.py": "imports nothing of arm", "test_rosio_bag.py": "does not import rosio.bag",
        "test_rosio_writer_x.py": None, "test_sim_cli.py": None, "test_graph_x.py": None}


def test_the_checker_sees_a_cycle_and_a_function_local_import(tmp_path):
    """The checks can fail: a cycle closed by an import inside a function is found."""
    g = {"a": {"b"}, "b": {"a"}, "c": set()}
    assert _cycles(g) == [["a", "b"]]
    src = tmp_path / "m.py"
    src.write_text("import os\n\ndef f():\n    from sim import params\n")
    found = list(_imports("pkg.m", src))
    assert ("sim", 4, False) in found and ("os", 1, True) in found
