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
    itself (its list of quotes, its elision of listings, the tables it writes), which lives in the
    script."""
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


def test_generated_tables_equal_their_data():
    mod = _make_docs()
    tags = {(doc, tag) for doc, tag, _, _ in mod.TABLES}
    assert {("docs/FAULT_TOLERANCE.md", "ft-designs"), ("docs/FAULT_TOLERANCE.md", "ft-limits"),
            ("docs/REPRODUCTION.md", "table"), ("docs/REPRODUCTION.md", "table-n10")} <= tags
    assert mod.table_mismatches() == []
    text = (ROOT / "docs" / "FAULT_TOLERANCE.md").read_text()
    # every table names the data it comes from, and that data is in the repository
    for doc, tag, _, build in mod.TABLES:
        first = build().splitlines()[0]
        assert first.startswith("Source: `"), (doc, tag, first)
        src = first.split("`")[1].split("/<")[0].split("/n{")[0]
        assert (ROOT / src).exists(), (doc, tag, src)
    # the N = 10 design of the table is the one the tool makes today (docs/data, not a hand-copied figure)
    n10 = json.loads((ROOT / "docs" / "data" / "fault_tolerance" / "n10.json").read_text())
    assert f"**{n10['fault_tolerance']['worst_required']['rho']:.5f}**" in text


def test_a_drifted_table_is_found(tmp_path, monkeypatch):
    import shutil
    mod = _make_docs()
    (tmp_path / "docs" / "data").mkdir(parents=True)
    shutil.copytree(ROOT / "docs" / "data" / "fault_tolerance", tmp_path / "docs" / "data" / "fault_tolerance")
    shutil.copy(ROOT / "docs" / "FAULT_TOLERANCE.md", tmp_path / "docs" / "FAULT_TOLERANCE.md")
    monkeypatch.setattr(mod, "ROOT", tmp_path)
    monkeypatch.setattr(mod, "TABLES", [t for t in mod.TABLES if t[1] == "ft-designs"])
    assert mod.table_mismatches() == []
    p = tmp_path / "docs" / "data" / "fault_tolerance" / "n10.json"
    d = json.loads(p.read_text())
    d["fault_tolerance"]["worst_required"]["rho"] += 2e-5      # a design that moved by one unit of the 5th digit
    p.write_text(json.dumps(d))
    assert [m[:2] for m in mod.table_mismatches()] == [("docs/FAULT_TOLERANCE.md", "ft-designs")]
    assert mod.write_tables() == [("docs/FAULT_TOLERANCE.md", "ft-designs")]
    assert mod.table_mismatches() == []
    moved = f"**{d['fault_tolerance']['worst_required']['rho']:.5f}**"
    assert moved in (tmp_path / "docs" / "FAULT_TOLERANCE.md").read_text()
    # a document without the markers is named, not skipped
    (tmp_path / "docs" / "FAULT_TOLERANCE.md").write_text("no table here\n")
    assert mod.table_mismatches()[0][2].endswith("no markers")


def test_the_foxglove_layout_is_what_make_docs_writes(tmp_path, monkeypatch):
    mod = _make_docs()
    assert mod.layout_mismatch() is False
    fl = mod._script("foxglove_layout")
    out = tmp_path / "foxglove_layout.json"
    out.write_text(fl.layout_text(40).replace("/arm/beam_marker", "/arm/old_marker"))
    monkeypatch.setattr(mod, "_script", lambda name: fl)
    monkeypatch.setattr(fl, "DEFAULT_OUT", out)
    assert mod.layout_mismatch() is True
    assert mod.write_layout() is True and mod.layout_mismatch() is False and not mod.write_layout()


def test_listings_are_elided_like_the_readme():
    mod = _make_docs()
    nodes = ["/arm/beam_simulator", "/arm/recorder"] + [f"/arm/segment_{i:02d}" for i in range(1, 41)]
    assert mod._elide(nodes) == ["/arm/beam_simulator", "/arm/recorder", "/arm/segment_01", "/arm/segment_02",
                                 "...", "/arm/segment_40"]
    assert mod._elide(nodes[:4]) == nodes[:4]


def test_readme_listings_carry_their_stamp():
    """The spawn block and the ros2 listings of the README come from `make docs DEMO=1`: a stamp line
    with date and machine, and the daemon sentence quoting that run's first call."""
    mod = _make_docs()
    text = (ROOT / "README.md").read_text()
    assert mod.readme_listing_stamps(text) == []
    m = mod.LISTINGS_STAMP.search(text)
    assert text[:m.start()].count("```") % 2 == 0            # the stamp is prose, not inside a block
    # the check can fail: without the stamp line, or with a sentence quoting another time
    assert mod.readme_listing_stamps(text[:m.start()] + text[m.end():]) != []
    f = mod.FIRST_CALL.search(text)
    other = text[:f.start(1)] + "99.9" + text[f.end(1):]
    assert mod.readme_listing_stamps(other) == ["the daemon sentence and the stamp line disagree"]


def test_every_command_against_the_running_arm_has_the_block_make_docs_writes():
    """`make docs DEMO=1` also runs the README's other commands against the arm (echo, hz, param,
    the kick) and writes their output and the rate sentence: each has its place in the README, and
    a replacement touches only its own command's output."""
    mod = _make_docs()
    text = (ROOT / "README.md").read_text()
    assert mod.RATE_SENTENCE.search(text) is not None
    for cmd, _ in mod.ARM_COMMANDS + [("topic hz /arm/segment_07/state", None)]:
        new = mod.replace_output(text, cmd, ["<out>"])
        start = text.index("\n", text.index(f"$ ros2 {cmd}")) + 1          # after the command's line
        end = re.compile(r"^(\$ |```)", re.M).search(text, start).start()   # the next command or the block's end
        assert new == text[:start] + "<out>\n" + text[end:], cmd
    with pytest.raises(SystemExit, match="no block for `ros2 topic hz /x`"):
        mod.replace_output(text, "topic hz /x", [])
    hz = ["average rate: 31.8", "\tmin: 0.009s", "average rate: 35.0", "\tmin: 0.009s", "average rate: 37.3",
          "\tmin: 0.009s window: 190", ""]
    assert mod.hz_shown(hz) == hz[:2] + ["..."] + hz[4:6] + ["^C"]
    with pytest.raises(SystemExit, match="reported 1 times"):
        mod.hz_shown(hz[:2])
    summary = ("summary: N=40 lockstep: 10 steps, 22.6 steps/s, ...\n  tip settling 0.4 s, deviation from "
               "offline max|dx| 1.37e-13 m = 4e-14 x max|x|\n")
    sentence = mod.rate_sentence(hz, summary)
    assert mod.RATE_SENTENCE.fullmatch(sentence) and "about 37 steps/s" in sentence and "22.6" in sentence


def test_exit_status_of_spawn_is_stated_once():
    """The README's exit codes of spawn.py are in one paragraph; the others refer to it."""
    text = (ROOT / "README.md").read_text()
    assert text.count("**Exit status of `spawn.py`.**") == 1
    assert "Exit status 1 means" not in text
    stopping = text[text.index("**Stopping.**"):text.index("**Looking at a run.**")]
    assert '"Exit status of `spawn.py`"' in stopping and "status 1" not in stopping


def test_the_fault_demo_ran_the_design_of_the_n10_table_row():
    """The fault demo's radii (README, docs/FAULT_TOLERANCE.md) and the N = 10 row of the design table
    are one design: the segment the demo killed is the worst one dead without fallback rows of that
    design, and its two radii are that design's scenario `dead j` (else `scripts/fault_demo.py` is
    to be run again; its command is in docs/data/fault_demo.json)."""
    import shutil
    import tempfile
    from spawner.faults import worst_dead_segment
    demo = json.loads((ROOT / "docs" / "data" / "fault_demo.json").read_text())
    row = ROOT / "docs" / "data" / "fault_tolerance" / f"n{demo['n']}.json"
    scen = {s["name"]: s for s in json.loads(row.read_text())["scenarios"]}[f"dead {demo['segment']}"]
    got = (demo["rho_one_dead"], demo["rho_one_dead_no_reconfig"])
    want = (scen["rho"], scen["rho_no_reconfig"])
    assert all(abs(a - b) <= 1e-6 for a, b in zip(got, want)), (got, want, demo["command"])
    with tempfile.TemporaryDirectory() as d:
        shutil.copy(row, Path(d) / "report.json")
        assert worst_dead_segment(d)[0] == demo["segment"]
    # the recovery the docs quote is the one the run's summary printed (from the kick's own step)
    rec = demo["runs"]["reconfigure"]
    assert rec["recovery_status"] == "recovered" and rec["kick_applied_s"] >= demo["kick_at_s"]


_MAKE = re.compile(r"(?:`|^\$? ?)make ([a-z][\w-]*)", re.M)
_SCRIPT = re.compile(r"\b(scripts/[\w/]+\.py)\b")
_MODULE = re.compile(r"python(?:3(?:\.\d+)?)? -m ([A-Za-z_][\w.]*)")
_PACKAGE_ROOTS = (ROOT, ROOT / "ros2_ws" / "src" / "soft_arm")


def _make_targets() -> set:
    return set(re.findall(r"^([a-z][\w-]*):", (ROOT / "Makefile").read_text(), re.M))


def _module_exists(name: str) -> bool:
    parts = name.split(".")
    for root in _PACKAGE_ROOTS:
        base = root.joinpath(*parts)
        if base.with_suffix(".py").is_file() or (base / "__init__.py").is_file():
            return True
    return False


def _documented_commands(text: str):
    """(make targets, script paths, project modules) a document names."""
    own = {p.name for root in _PACKAGE_ROOTS for p in root.iterdir() if (p / "__init__.py").is_file()}
    modules = {m for m in _MODULE.findall(text) if m.split(".")[0] in own}
    return set(_MAKE.findall(text)), set(_SCRIPT.findall(text)), modules


def test_every_documented_make_target_script_and_module_exists():
    targets = _make_targets()
    missing = []
    for doc in DOCS + [ROOT / "BENCHMARKS.md"]:
        makes, scripts, modules = _documented_commands(doc.read_text())
        missing += [(doc.name, f"make {t}") for t in sorted(makes - targets)]
        missing += [(doc.name, s) for s in sorted(scripts) if not (ROOT / s).is_file()]
        missing += [(doc.name, f"python -m {m}") for m in sorted(modules) if not _module_exists(m)]
    assert not missing, missing


def test_the_command_check_can_fail():
    makes, scripts, modules = _documented_commands(
        "run `make demo` or `make nonsense`, then scripts/spawn.py and scripts/gone.py, "
        "python -m synthesis check, python -m soft_arm.recorder, python -m synthesis.nothing, python -m pip")
    assert makes == {"demo", "nonsense"} and "nonsense" not in _make_targets() and "demo" in _make_targets()
    assert scripts == {"scripts/spawn.py", "scripts/gone.py"} and not (ROOT / "scripts/gone.py").exists()
    assert modules == {"synthesis", "soft_arm.recorder", "synthesis.nothing"}      # pip is not the project's
    assert _module_exists("soft_arm.recorder") and _module_exists("synthesis")
    assert not _module_exists("synthesis.nothing")
