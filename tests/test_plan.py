"""The deployment plan reader (spawner.plan): validation, one-line errors, the spawner's checks, fuzz."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import example, given, settings, strategies as st

from fuzz_budget import examples

from common.errors import PlanError
from spawner.plan import Plan, address_is_local, gain_digest, parse_plan, parse_text, read_plan

ROOT = Path(__file__).resolve().parents[1]

BASE = {"n": 10, "hosts": {"sim": {"address": "10.213.0.1", "simulator": True, "recorder": True},
                           "a": {"address": "10.213.0.2", "segments": "1-5"},
                           "b": {"address": "10.213.0.3", "segments": "6-10"}}}


def _plan(**over):
    d = yaml.safe_load(yaml.safe_dump(BASE, sort_keys=False))
    for k, v in over.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    return d


def test_the_required_plan_parses_with_defaults():
    p = parse_plan(_plan(), "p.yaml")
    assert isinstance(p, Plan) and p.n == 10 and [h.name for h in p.hosts] == ["sim", "a", "b"]
    assert p.host("a").segments == (1, 2, 3, 4, 5) and p.host("b").segments == tuple(range(6, 11))
    assert p.simulator_host.name == "sim" and p.recorder_host.name == "sim"
    assert (p.mode, p.duration, p.domain_id, p.shared_memory) == ("lockstep", 20.0, 0, False)
    assert p.discovery.mode == "peers" and p.server_host is None
    assert p.addresses == ["10.213.0.1", "10.213.0.2", "10.213.0.3"]
    assert p.processes_on("sim") == 2 and p.processes_on("a") == 5 and p.processes_on("a", per_segment=False) == 1


def test_server_mode_defaults_to_the_simulator_host():
    p = parse_plan(_plan(discovery={"mode": "server"}), "p.yaml")
    assert p.discovery.server_host == "sim" and p.discovery.port == 11811 and p.server_host.address == "10.213.0.1"


@pytest.mark.parametrize("mutate, where, words", [
    (lambda d: d["hosts"]["b"].update(segments="6-9"), "hosts", "segment 10 is on no host"),
    (lambda d: d["hosts"]["b"].update(segments="5-10"), "hosts.b.segments", "segment 5 is also on host a"),
    (lambda d: d["hosts"]["b"].update(segments="6-11"), "hosts.b.segments", "beyond n = 10"),
    (lambda d: d["hosts"]["a"].update(simulator=True), "hosts", "exactly one host has simulator"),
    (lambda d: d["hosts"]["sim"].update(simulator=False), "hosts", "exactly one host has simulator"),
    (lambda d: d["hosts"]["a"].update(address="10.213.0.300"), "hosts.a.address", "IPv4 address"),
    (lambda d: d["hosts"]["a"].update(address="10.213.0.1"), "hosts.a.address", "also the address of host sim"),
    (lambda d: d["hosts"]["a"].update(address="224.0.0.1"), "hosts.a.address", "unicast"),
    (lambda d: d["hosts"]["a"].pop("address"), "hosts.a", "missing key address"),
    (lambda d: d["hosts"]["a"].update(colour="red"), "hosts.a.colour", "unknown key"),
    (lambda d: d.update(speed=3), "speed", "unknown key"),
    (lambda d: d.update(mode="fast"), "mode", "must be one of lockstep, realtime"),
    (lambda d: d.update(domain_id=300), "domain_id", "must be in [0, 232]"),
    (lambda d: d.update(duration=-1), "duration", "must be in"),
    (lambda d: d.update(rate=0), "rate", "must be in (0"),
    (lambda d: d.update(shared_memory="yes"), "shared_memory", "true or false"),
    (lambda d: d.update(gain_digest="md5:1"), "gain_digest", "sha256"),
    (lambda d: d.update(discovery={"mode": "mdns"}), "discovery.mode", "peers, server"),
    (lambda d: d.update(discovery={"mode": "server", "server_host": "c"}), "discovery.server_host", "host of the plan"),
    (lambda d: d.update(discovery={"mode": "peers", "server_host": "sim"}), "discovery.server_host", "only with"),
    (lambda d: d.update(discovery={"mode": "server", "port": 80}), "discovery.port", "must be in [1024"),
    (lambda d: d["hosts"].update(c={"address": "10.213.0.4"}), "hosts.c", "runs nothing"),
    (lambda d: d["hosts"].update({"9x": {"address": "10.213.0.4", "recorder": False}}), "hosts", "host name"),
    (lambda d: d["hosts"]["a"].update(segments="5-1"), "hosts.a.segments", "upwards"),
    (lambda d: d.update(n=2), "n", "must be in [3"),
    (lambda d: d.pop("hosts"), "p.yaml", "missing key hosts"),
    (lambda d: d["hosts"]["a"].update(foxglove="10.213.0.2:http"), "hosts.a.foxglove", "integer port"),
    (lambda d: d["hosts"]["a"].update(foxglove=70000), "hosts.a.foxglove", "'70000'"),
    (lambda d: d["hosts"]["a"].update(foxglove=True), "hosts.a.foxglove", "[HOST:]PORT"),
    (lambda d: d["hosts"]["a"].update(foxglove=[8765]), "hosts.a.foxglove", "[HOST:]PORT"),
    (lambda d: d["hosts"]["a"].update(foxglove=":8765"), "hosts.a.foxglove", "HOST must not be empty"),
    (lambda d: d["hosts"]["a"].update(foxglove="10.213.0.3:8765"), "hosts.a.foxglove", "the host's address"),
    (lambda d: (d["hosts"]["a"].update(foxglove=8765), d["hosts"]["b"].update(foxglove=8766)), "hosts",
     "at most one host has foxglove (found a, b)"),
])
def test_a_bad_plan_is_one_line_naming_the_key(mutate, where, words):
    d = _plan()
    mutate(d)
    with pytest.raises(PlanError) as e:
        parse_plan(d, "p.yaml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("p.yaml") and where in msg and words in msg, msg


def test_the_bridge_key_names_one_host_and_the_flags_grammar():
    d = _plan()
    d["hosts"]["a"]["foxglove"] = "10.213.0.2:0"
    p = parse_plan(d, "p.yaml")
    assert p.host("a").foxglove == "10.213.0.2:0" and p.host("sim").foxglove is None
    assert p.processes_on("a") == 6           # the bridge is one more participant
    d["hosts"]["a"]["foxglove"] = 8765        # a bare port: the flag's 127.0.0.1
    assert parse_plan(d, "p.yaml").host("a").foxglove == "8765"
    d["hosts"]["a"].pop("foxglove")
    d["hosts"]["sim"]["foxglove"] = "0.0.0.0:9000"
    assert parse_plan(d, "p.yaml").host("sim").foxglove == "0.0.0.0:9000"
    d["hosts"]["c"] = {"address": "10.213.0.4", "foxglove": 9001}      # the bridge alone is not a host's work
    d["hosts"]["sim"].pop("foxglove")
    with pytest.raises(PlanError, match="hosts.c: runs nothing"):
        parse_plan(d, "p.yaml")


def test_read_plan_file_errors(tmp_path):
    with pytest.raises(PlanError, match="cannot read"):
        read_plan(tmp_path / "none.yaml")
    f = tmp_path / "p.yaml"
    f.write_text("n: [1,\n")
    with pytest.raises(PlanError, match="not YAML at line"):
        read_plan(f)
    f.write_text(yaml.safe_dump(BASE, sort_keys=False))
    assert read_plan(f).n == 10


def test_address_is_local_and_digest(tmp_path):
    assert address_is_local("127.0.0.1")
    assert not address_is_local("10.213.254.254")
    (tmp_path / "K.npz").write_bytes(b"abc")
    assert gain_digest(tmp_path) == "sha256:ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def _spawn(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "spawn.py"), *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def test_spawner_refuses_before_anything_starts(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(BASE, sort_keys=False))
    out = tmp_path / "run"
    cases = [
        (["--plan", f], "needs --host"),
        (["--host", "a"], "needs --plan"),
        (["--plan", f, "--host", "c"], "'c' is not a host of the plan"),
        # 10.213.0.2 is not on this machine (outside a test-host namespace).
        (["--plan", f, "--host", "a"], "10.213.0.2 is not an address of this machine"),
    ]
    for argv, words in cases:
        r = _spawn(*argv, "--out", out)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and words in lines[0], r.stderr
        assert not out.exists()
    # On a host whose address is here, flags must agree with the plan off the simulator host.
    d = _plan()
    d["hosts"]["a"]["address"] = "127.0.0.1"
    f.write_text(yaml.safe_dump(d))
    for argv, words in [(["--duration", "5"], "duration: the plan says 20.0, --duration says 5.0"),
                        (["--mode", "realtime"], "mode: the plan says lockstep"),
                        (["--n", "12"], "n: the plan says 10, --n says 12"),
                        (["--domain-id", "3"], "domain_id: the plan says 0")]:
        r = _spawn("--plan", f, "--host", "a", "--out", out, *argv)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and words in lines[0], r.stderr
        assert not out.exists()


def test_plan_gain_digest_mismatch_is_refused(tmp_path, domain_id):
    """The gains are checked under the domain lock: the plan's domain is leased (on domain 0, another
    arm of this machine, e.g. `make demo`, would make this a "domain in use" refusal)."""
    from graph_fixtures import gains_for
    g = gains_for(10)
    d = _plan(gains=str(g), gain_digest="sha256:" + "0" * 64, domain_id=domain_id)
    d["hosts"]["a"]["address"] = "127.0.0.1"
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(d))
    r = _spawn("--plan", f, "--host", "a", "--out", tmp_path / "run", "--skip-check", "--probe-timeout", "0")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "differs from the plan's gain_digest" in lines[0], r.stderr
    assert not (tmp_path / "run").exists()


# -- fuzz: whatever the text, the reader returns a Plan or raises PlanError with one line --------
_scalars = st.one_of(st.none(), st.booleans(), st.integers(-5, 300), st.floats(allow_nan=True),
                     st.text(max_size=12), st.sampled_from(["1-5", "6-10", "10.213.0.9", "server", "peers", "x"]))
_values = st.recursive(_scalars, lambda c: st.one_of(st.lists(c, max_size=3),
                                                     st.dictionaries(st.text(max_size=8), c, max_size=3)),
                       max_leaves=8)
_keys = st.sampled_from(["n", "hosts", "mode", "duration", "rate", "domain_id", "discovery", "shared_memory",
                         "gains", "gain_digest", "address", "segments", "simulator", "recorder", "port",
                         "server_host", "foxglove", "zz"])


def _mutated():
    host = st.fixed_dictionaries({}, optional={"address": st.one_of(_values, st.just("10.213.0.5")),
                                               "segments": st.one_of(_values, st.just("1-10")),
                                               "simulator": st.one_of(st.booleans(), _values),
                                               "recorder": st.booleans(),
                                               "foxglove": st.one_of(_values, st.sampled_from(
                                                   ["8765", "127.0.0.1:0", "10.213.0.5:8765", "x:1", ":1"]))})
    return st.fixed_dictionaries({}, optional={
        "n": st.one_of(st.integers(-1, 20), _values), "hosts": st.one_of(st.dictionaries(st.text(max_size=5), host,
                                                                                          max_size=3), _values),
        "mode": _values, "discovery": st.one_of(st.dictionaries(_keys, _values, max_size=3), _values),
        "domain_id": _values, "duration": _values, "gain_digest": _values})


@settings(derandomize=True, max_examples=examples(300), deadline=None)
@given(doc=st.one_of(_mutated(), st.dictionaries(_keys, _values, max_size=5), _values))
@example(doc={"\n": 0})                                  # a key with a newline: still one line
@example(doc={"n": 4, "hosts": {"a": {"address": "10.0.0.1", "segments": "1-4", "simulator": True, "x\ty": 1}}})
def test_fuzz_plan_documents(doc):
    try:
        p = parse_plan(doc, "f.yaml")
    except PlanError as e:
        assert "\n" not in str(e) and str(e).startswith("f.yaml")
    else:
        assert sorted(s for h in p.hosts for s in h.segments) == list(range(1, p.n + 1))
        assert sum(h.simulator for h in p.hosts) == 1
        assert sum(h.foxglove is not None for h in p.hosts) <= 1


@settings(derandomize=True, max_examples=examples(300), deadline=None)
@given(text=st.one_of(st.text(max_size=200), st.builds(lambda a, b: yaml.safe_dump(BASE)[:a] + b,
                                                        st.integers(0, 200), st.text(max_size=20))))
def test_fuzz_plan_text(text):
    try:
        parse_text(text, "f.yaml")
    except PlanError as e:
        assert "\n" not in str(e)
