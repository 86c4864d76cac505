"""The README and docs against the tools: every documented command and flag exists, every quoted
figure of a design equals its source (``make docs`` regenerates them)."""

import json
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _parsers():
    from ros2lite.__main__ import build_parser as ros2_parser
    from sim.__main__ import build_parser as sim_parser
    from spawner.settings import build_parser as spawn_parser
    from synthesis.__main__ import check_parser, design_parser
    return {"spawn": spawn_parser(), "synthesis": design_parser(), "synthesis check": check_parser(),
            "ros2": ros2_parser(), "sim": sim_parser()}


_CMD = re.compile(r"(scripts/spawn\.py|python -m synthesis check|python -m synthesis|python -m sim|^\$ ros2|`ros2)"
                  r"([^`\n]*)", re.M)


def _commands():
    """(doc, tool, argument words) of every command line in the docs."""
    found = []
    for doc in DOCS:
        for m in _CMD.finditer(doc.read_text()):
            head, rest = m.group(1), m.group(2)
            tool = {"scripts/spawn.py": "spawn", "python -m synthesis check": "synthesis check",
                    "python -m synthesis": "synthesis", "python -m sim": "sim"}.get(head, "ros2")
            rest = rest.split("#")[0].split("|")[0]
            try:
                words = shlex.split(rest.replace("...", ""))
            except ValueError:
                words = rest.split()
            found.append((doc.name, tool, words))
    return found


def _options(parser):
    import argparse
    out = set()
    for a in parser._actions:
        out.update(a.option_strings)
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                out.update(_options(sub))
    return out


def _subcommand(parser, words):
    """Follow the verbs in ``words`` down the sub-parsers; returns (parser, path) or raises KeyError."""
    import argparse
    path = []
    for w in words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or w.startswith("-"):
            break
        if w not in subs[0].choices:
            if path:      # a positional argument of the verb
                break
            raise KeyError(w)
        parser = subs[0].choices[w]
        path.append(w)
    return parser, path


def test_every_documented_flag_and_verb_exists():
    parsers = _parsers()
    missing = []
    for doc, tool, words in _commands():
        if tool == "sim" and words and words[0] in ("simulate", "validate"):
            continue                      # the sim CLI's verbs are checked by tests/test_sim_cli.py
        parser = parsers[tool]
        if tool == "ros2":
            # ros2cli's own commands of a full install (bag, security, ...) are named too; the
            # project's command families are checked verb by verb
            if not words or words[0] not in ("node", "topic", "param", "service", "interface", "daemon"):
                continue
            try:
                parser, _ = _subcommand(parser, words)
            except KeyError as e:
                missing.append((doc, "ros2 " + " ".join(words), f"verb {e}"))
                continue
        opts = _options(parser)
        for w in words:
            flag = w.split("=")[0]
            if re.fullmatch(r"--[a-zA-Z][\w-]*|-[a-zA-Z]", flag) and flag not in opts:
                missing.append((doc, tool + " " + " ".join(words), flag))
    assert not missing, missing


def test_the_flag_check_can_fail():
    parsers = _parsers()
    assert "--kill" in _options(parsers["spawn"]) and "--no-such-flag" not in _options(parsers["spawn"])
    with pytest.raises(KeyError):
        _subcommand(parsers["ros2"], ["nonsense"])
    parser, path = _subcommand(parsers["ros2"], ["param", "describe", "/arm/segment_07", "k_w"])
    assert path == ["param", "describe"] and "--include-hidden-nodes" in _options(parser)


def _make_docs():
    """scripts/make_docs.py, loaded from its file: what is tested here is the ``make docs`` command
    itself (its list of quotes, its elision of listings), which lives in the script; the reusable
    part (the limits table) is in :mod:`synthesis.fault_tables`."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_docs", ROOT / "scripts" / "make_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quoted_design_figures_equal_their_source():
    mod = _make_docs()
    assert len(mod.QUOTES) >= 8
    assert mod.mismatches() == []


def test_a_changed_quote_is_found(tmp_path, monkeypatch):
    mod = _make_docs()
    (tmp_path / "docs" / "data").mkdir(parents=True)
    (tmp_path / "docs" / "data" / "fault_demo.json").write_text(json.dumps({"rho_one_dead": 0.99372}))
    (tmp_path / "README.md").write_text("has spectral radius 0.9938 at 100 Hz with its\n"
                                        "neighbours on their fallback rows")
    monkeypatch.setattr(mod, "ROOT", tmp_path)
    monkeypatch.setattr(mod, "QUOTES", mod.QUOTES[:1])
    assert mod.mismatches() == [("README.md", mod.QUOTES[0][1], "0.9938", "0.9937")]
    mod.write_quotes()
    assert mod.mismatches() == []


def test_listings_are_elided_like_the_readme():
    mod = _make_docs()
    nodes = ["/arm/beam_simulator", "/arm/recorder"] + [f"/arm/segment_{i:02d}" for i in range(1, 41)]
    assert mod._elide(nodes) == ["/arm/beam_simulator", "/arm/recorder", "/arm/segment_01", "/arm/segment_02",
                                 "...", "/arm/segment_40"]
    assert mod._elide(nodes[:4]) == nodes[:4]


def test_the_limits_table_shows_its_data():
    from synthesis.fault_tables import LIMITS_DATA, LIMITS_DOC, limits_block, limits_table, read_limits
    rows = read_limits(ROOT / LIMITS_DATA)
    m = limits_block((ROOT / LIMITS_DOC).read_text())
    assert m is not None, f"{LIMITS_DOC}: no limits table"
    assert m.group(0).splitlines() == limits_table(rows)
    assert len(rows) >= 10 and len(m.group(0).splitlines()) == 2 + len({r["n"] for r in rows})


def test_a_changed_limit_is_written_into_the_table(tmp_path):
    from synthesis.fault_tables import LIMITS_DATA, LIMITS_DOC, limits_block, write_limits_table
    (tmp_path / Path(LIMITS_DATA).parent).mkdir(parents=True)
    (tmp_path / "docs").mkdir()
    doc = (ROOT / LIMITS_DOC).read_text()
    (tmp_path / LIMITS_DOC).write_text(doc)
    rows = [json.loads(line) for line in (ROOT / LIMITS_DATA).read_text().splitlines() if line.strip()]
    first = next(r for r in rows if r["n"] == 4 and not r["damping"] and r["rate_hz"] == 100.0 and "error" not in r)
    first["worst_rho"] = 0.5
    (tmp_path / LIMITS_DATA).write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert write_limits_table(tmp_path) is True
    new = (tmp_path / LIMITS_DOC).read_text()
    row4 = next(line for line in limits_block(new).group(0).splitlines() if line.startswith("| 4 |"))
    assert row4.split("|")[2].strip().startswith("**0.50000**")
    assert new.replace(row4, "") == doc.replace(next(line for line in doc.splitlines() if line.startswith("| 4 | **")
                                                      and "no damping needed" in line), "")
    assert write_limits_table(tmp_path) is False


#: docs/ARCHITECTURE.md is a map: short lines, a file read in one sitting (details live in the docs it points to).
ARCHITECTURE_MAX_LINE, ARCHITECTURE_MAX_LINES = 200, 210


def _too_long(text: str, max_line: int) -> list:
    return [(no, len(line)) for no, line in enumerate(text.splitlines(), 1) if len(line) > max_line]


def test_the_architecture_map_stays_a_map():
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    assert len(text.splitlines()) <= ARCHITECTURE_MAX_LINES, (
        f"docs/ARCHITECTURE.md has {len(text.splitlines())} lines (at most {ARCHITECTURE_MAX_LINES}): "
        "move detail to docs/GRAPH.md, docs/FORMATS.md or BENCHMARKS.md")
    assert _too_long(text, ARCHITECTURE_MAX_LINE) == [], "lines longer than 200 characters (line, length)"
    assert _too_long("a\n" + "b" * 201 + "\n", ARCHITECTURE_MAX_LINE) == [(2, 201)]
