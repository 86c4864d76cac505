"""Every file of the repository that the README, BENCHMARKS.md and docs/ name exists.

A moved script, test or data file leaves its old path in the prose; a reader (or a command copied
from a doc) then meets a file that is not there. CHANGELOG.md is not checked: it names the old
paths on purpose.
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").glob("*.md")),
        ROOT / "ros2_ws" / "src" / "soft_arm" / "config" / "README_gains.md"]
#: a path of the repository: a top directory of the tree, then a file with an extension
PATH = re.compile(r"(?<![\w./:-])((?:scripts|tests|docs|common|sim|arm|synthesis|rosio|ros2lite|spawner|ros2_ws)"
                  r"/[\w./-]*\w\.(?:py|md|json|jsonl|npz|png|yaml|log|txt))(?![\w/])")


def missing(text: str, root: Path = ROOT) -> list:
    """The repository paths ``text`` names that do not exist. Not counted: placeholders (``nN``), a
    path at a commit (``git show REV:path``), and what a quoted command writes (``> path``)."""
    out = set()
    for m in PATH.finditer(text):
        p = m.group(1)
        if re.search(r"nN\b|NN\b", p) or text[:m.start()].rstrip(" ").endswith(">") or (root / p).exists():
            continue
        out.add(p)
    return sorted(out)


def test_every_path_the_docs_name_exists():
    bad = {d.relative_to(ROOT).as_posix(): m for d in DOCS if (m := missing(d.read_text()))}
    assert not bad, bad


def test_the_path_check_can_fail(tmp_path):
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "spawn.py").write_text("")
    text = ("run `scripts/spawn.py --n 4`, then scripts/gone.py; data in docs/data/fault_tolerance/nN.json "
            "and out/run/summary.json, see https://example.org/docs/x.md, `git show abc:sim/old.py`, "
            "`scripts/spawn.py > scripts/run.log`")
    assert missing(text, tmp_path) == ["scripts/gone.py"]
