"""docs/ARCHITECTURE.md stays a map: short, readable, and every file and name it points to exists.

A newcomer reads it to find where a change goes; a map that points at a moved module, or that
has grown back into a specification, fails here.
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "ARCHITECTURE.md"
MAX_LINES = 200
MAX_WIDTH = 200
#: the map's sections (in the spirit of rust-analyzer's architecture.md)
SECTIONS = ["## Bird's-eye view", "## Code map", "## Dependencies point one way", "## One home per concept",
            "## Invariants", "## What never changes without a deprecation"]
#: package -> its source directory, for the dotted names the map quotes
PACKAGE_DIRS = {"common": ROOT / "common", "sim": ROOT / "sim", "arm": ROOT / "arm", "synthesis": ROOT / "synthesis",
                "rosio": ROOT / "rosio", "ros2lite": ROOT / "ros2lite", "spawner": ROOT / "spawner",
                "soft_arm": ROOT / "ros2_ws" / "src" / "soft_arm" / "soft_arm"}


def _size_problems(text: str) -> list:
    lines = text.splitlines()
    out = [f"{len(lines)} lines (a map has at most {MAX_LINES})"] if len(lines) > MAX_LINES else []
    out += [f"line {no}: {len(line)} characters" for no, line in enumerate(lines, 1) if len(line) > MAX_WIDTH]
    out += [f"no section {s!r}" for s in SECTIONS if s not in lines]
    return out


def _defines(path: Path, name: str) -> bool:
    src = path.read_text()
    n = re.escape(name)
    return re.search(rf"^\s*(async def|def|class)\s+{n}\b|^{n}\s*(:|=)", src, re.M) is not None


def _dangling(text: str, root: Path = ROOT) -> list:
    """The quoted paths (``x/y.py``, ``X.md``; not a run's outputs such as ``summary.json``) and dotted
    names (``pkg.mod.attr``) that do not exist."""
    dirs = {k: root / v.relative_to(ROOT) for k, v in PACKAGE_DIRS.items()}
    out = []
    for tok in sorted(set(re.findall(r"`([^`\s]+)`", text))):
        if re.fullmatch(r"[\w./-]+\.(py|md|txt)", tok):
            # a bare name is one of the directory the sentence is about (scripts/, tests/)
            bases = (root, root / "docs", root / "scripts", root / "tests", root / "ros2_ws" / "src" / "soft_arm")
            if not any((base / tok).exists() for base in bases):
                out.append(tok)
        elif re.fullmatch(r"[a-z_0-9]+(\.\w+)+", tok) and tok.split(".")[0] in dirs:
            parts = tok.split(".")
            d, k = dirs[parts[0]], 1
            while k < len(parts) and ((d / parts[k]).is_dir() or (d / f"{parts[k]}.py").is_file()):
                d, k = d / parts[k], k + 1
            f = d / "__init__.py" if d.is_dir() else d.with_suffix(".py")
            # a name left over is an attribute of the module reached (a class's method: its class is enough)
            if k < len(parts) and not _defines(f, parts[k]):
                out.append(tok)
    return out


def test_the_map_is_short_and_has_its_sections():
    assert _size_problems(DOC.read_text()) == []


def test_every_file_and_name_on_the_map_exists():
    assert _dangling(DOC.read_text()) == []


def test_the_checks_can_fail():
    short = "\n".join(SECTIONS) + "\n"
    assert _size_problems(short) == []
    long_line = short + "x" * (MAX_WIDTH + 1) + "\n"
    assert _size_problems(long_line) == [f"line {len(SECTIONS) + 1}: {MAX_WIDTH + 1} characters"]
    too_long = short + "x\n" * MAX_LINES
    assert _size_problems(too_long) == [f"{len(SECTIONS) + MAX_LINES} lines (a map has at most {MAX_LINES})"]
    assert _size_problems(short.replace("## Invariants\n", "## Rules\n")) == ["no section '## Invariants'"]
    assert _dangling("`synthesis/fault_tables.py`, `sim.plant.no_such_function`, `arm.gone.X`, `summary.json`, "
                     "`sim.plant.make_plant`, `soft_arm.runtime.run_node`, `common/atomic.py`, `spawn.py`") == \
        ["arm.gone.X", "sim.plant.no_such_function", "synthesis/fault_tables.py"]
