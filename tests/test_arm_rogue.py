"""Who may publish: the ready-frame grammar, the roster, the rogue bookkeeping (arm.rogue) and what the
segment's and the simulator's cores do about a rogue (docs/GRAPH.md "Who may publish")."""

import json

import pytest

from arm.control_law import SegmentLaw
from arm.messages import is_ready, parse_ready, ready_digest, ready_frame
from arm.rogue import (PERSIST_S, Roster, RogueWatch, gid_hex, parse_roster, roster_text, topic_kind)
from arm.segment import SegmentCore

DIGEST = "sha256:" + "ab" * 32
G_STATE, G_CMD = "01" * 16, "02" * 16
CMD3 = "/arm/segment_03/command"
STATE3 = "/arm/segment_03/state"


# -- the handshake's grammar -----------------------------------------------------------------
def test_ready_frame_carries_digest_and_gids_and_parses_back():
    f = ready_frame(DIGEST, {"state": G_STATE, "command": G_CMD})
    assert f == f"ready {DIGEST} state={G_STATE} command={G_CMD}"
    assert parse_ready(f) == (DIGEST, {"state": G_STATE, "command": G_CMD})
    assert ready_digest(f) == DIGEST
    assert is_ready("command", f, [], [], [])
    f2 = ready_frame("", {"state": G_STATE, "command": ""})    # an unknown GID is left out
    assert f2 == f"ready state={G_STATE}" and parse_ready(f2) == ("", {"state": G_STATE})


def test_old_frames_without_gids_are_still_accepted():
    assert parse_ready("ready") == ("", {})
    assert parse_ready(f"ready {DIGEST}") == (DIGEST, {})
    assert ready_digest(f"ready {DIGEST}") == DIGEST
    assert parse_ready("") == ("", {}) and parse_ready("left_lost") == ("", {})
    # a malformed GID is not taken (not hex), an unknown key is ignored
    assert parse_ready(f"ready state=XYZ other=1 command={G_CMD}") == ("", {"command": G_CMD})
    with pytest.raises(ValueError, match="not lowercase hex"):
        ready_frame("", {"state": "not hex"})


def test_gid_hex_and_topic_kind():
    assert gid_hex([1, 2, 255]) == "0102ff" and gid_hex(b"\x00\x10") == "0010"
    assert topic_kind(CMD3) == "command" and topic_kind(STATE3) == "state"
    assert topic_kind("/arm/segment_03/sensor") == "sensor" and topic_kind("/clock") == ""


# -- the roster --------------------------------------------------------------------------------
def test_roster_retires_a_replaced_gid_until_it_leaves_the_graph():
    r = Roster(3)
    assert r.announce({CMD3: "aa", STATE3: "bb"}) == [(CMD3, "", "aa"), (STATE3, "", "bb")]
    assert r.announce({CMD3: "aa"}) == []                      # the resent handshake: no change
    assert r.announce({CMD3: "cc"}) == [(CMD3, "aa", "cc")]    # respawned
    assert r.allowed[CMD3] == {"cc"} and r.retired == {CMD3: {"aa"}}
    assert r.retired_topics() == [CMD3]
    assert r.prune({CMD3: [("aa", "/arm/segment_03"), ("cc", "/arm/segment_03")]}) == []   # still there
    assert r.prune({STATE3: []}) == []                          # a topic not listed keeps its retired GIDs
    assert r.prune({CMD3: [("cc", "/arm/segment_03")]}) == [(CMD3, "aa")]
    assert r.retired == {}
    allowed, retired = parse_roster(r.text())
    assert allowed == {CMD3: {"cc"}, STATE3: {"bb"}} and retired == {}
    d = json.loads(r.text())
    assert d["format_version"] == 1 and d["n"] == 3


@pytest.mark.parametrize("text, what", [("{", "not JSON"), ('{"format_version": 2}', "format_version 2"),
                                        ('[1]', "format_version None"),
                                        ('{"format_version": 1, "topics": {"/t": [1]}}', "lists of GID strings")])
def test_a_malformed_roster_is_one_line(text, what):
    with pytest.raises(ValueError, match=what):
        parse_roster(text)


# -- persistence, retired GIDs, leave and return --------------------------------------------------
def _watch(on_rogue="fault"):
    w = RogueWatch([CMD3, STATE3], on_rogue)
    w.set_roster({CMD3: {"aa"}, STATE3: {"bb"}})
    return w


def test_nothing_is_judged_before_the_roster():
    w = RogueWatch([CMD3])
    assert not w.known()
    assert w.observe({CMD3: [("ee", "/x")]}, 0.0, 0.0) == ([], [])
    assert w.observe({CMD3: [("ee", "/x")]}, 10.0, 1.0) == ([], [])   # the clock did not start either
    w.set_roster({CMD3: {"aa"}})
    assert w.observe({CMD3: [("ee", "/x")]}, 10.5, 1.5) == ([], [])


def test_a_stranger_counts_only_after_it_persisted_more_than_two_seconds():
    w = _watch()
    listing = {CMD3: [("aa", "/arm/segment_03"), ("ee", "/evil")], STATE3: [("bb", "/arm/segment_03")]}
    assert w.observe(listing, 100.0, 1.0) == ([], [])
    assert w.observe(listing, 100.0 + PERSIST_S, 1.5) == ([], [])        # exactly 2 s: not yet
    new, left = w.observe(listing, 100.0 + PERSIST_S + 0.5, 2.0)
    assert left == [] and len(new) == 1
    r = new[0]
    assert (r.topic, r.gid, r.node, r.first_seen_s, r.action) == (CMD3, "ee", "/evil", 1.0, "ignored_command")
    assert w.faulted_topics() == {CMD3} and w.active_topics() == {CMD3}
    assert w.observe(listing, 200.0, 3.0) == ([], [])                    # reported once
    assert len(w.rogues) == 1


def test_a_brief_stranger_is_forgotten():
    w = _watch()
    assert w.observe({CMD3: [("ee", "/evil")]}, 0.0, 0.0) == ([], [])
    assert w.observe({CMD3: []}, 1.5, 0.5) == ([], [])                  # gone within 2 s
    assert w.observe({CMD3: [("ee", "/evil")]}, 3.0, 1.0) == ([], [])   # back: its clock starts again
    assert w.observe({CMD3: [("ee", "/evil")]}, 4.5, 1.5) == ([], [])
    assert w.rogues == []


def test_a_retired_gid_is_not_a_false_alarm():
    w = RogueWatch([CMD3])
    w.set_roster({CMD3: {"new"}}, {CMD3: {"old"}})     # respawned: the killed writer lingers
    listing = {CMD3: [("old", "/arm/segment_03"), ("new", "/arm/segment_03")]}
    for t in range(20):
        assert w.observe(listing, float(t), None) == ([], [])
    assert w.rogues == []


def test_leave_and_return():
    w = _watch()
    bad = {STATE3: [("bb", "/arm/segment_03"), ("ee", "/evil")]}
    w.observe(bad, 0.0, 0.0)
    new, _ = w.observe(bad, 2.5, 0.5)
    assert [r.action for r in new] == ["neighbour_lost"]
    new, left = w.observe({STATE3: [("bb", "/arm/segment_03")]}, 3.0, 0.6)
    assert new == [] and [r.gid for r in left] == ["ee"] and left[0].left_s == 0.6
    assert w.faulted_topics() == set()
    w.observe(bad, 10.0, 2.0)                                  # back: a new report after 2 s again
    assert w.observe(bad, 11.0, 2.1) == ([], [])
    new, _ = w.observe(bad, 12.5, 2.5)
    assert len(new) == 1 and new[0].first_seen_s == 2.0
    assert [(r["gid"], r["left_s"]) for r in w.records()] == [("ee", 0.6), ("ee", None)]


def test_a_rogue_the_roster_later_allows_has_left():
    w = _watch()
    lst = {CMD3: [("cc", "/arm/segment_03")]}
    w.observe(lst, 0.0, 0.0)
    assert len(w.observe(lst, 2.5, 0.5)[0]) == 1
    w.set_roster({CMD3: {"cc"}}, {CMD3: {"aa"}})
    new, left = w.observe(lst, 3.0, 0.6)
    assert new == [] and [r.gid for r in left] == ["cc"]


def test_log_only_counts_and_acts_on_nothing():
    w = _watch("log")
    lst = {CMD3: [("ee", "/evil")]}
    w.observe(lst, 0.0, 0.0)
    new, _ = w.observe(lst, 2.5, 0.5)
    assert [r.action for r in new] == ["logged"] and w.faulted_topics() == set() and w.active_topics() == {CMD3}
    with pytest.raises(ValueError, match="on_rogue"):
        RogueWatch([CMD3], "ignore")


def test_a_topic_without_an_announced_gid_is_not_policed():
    w = RogueWatch([CMD3, STATE3])
    w.set_roster({STATE3: {"bb"}})             # segment 3 sent an old handshake: no command GID
    lst = {CMD3: [("ee", "/evil")]}
    w.observe(lst, 0.0, 0.0)
    assert w.observe(lst, 5.0, 1.0) == ([], [])


# -- what the segment's core does --------------------------------------------------------------
DT = 10_000_000
KW, KV = (-1.0, -10.0, -1.0), (-0.5, -10.0, -0.5)
BANDS = {"nominal": (KW, KV), "left_lost": ((0.0, -12.0, -1.0), (0.0, -11.0, -0.5)),
         "right_lost": ((-1.0, -13.0, 0.0), (-0.5, -12.0, 0.0)), "both_lost": ((0.0, -14.0, 0.0), (0.0, -13.0, 0.0))}
S2 = "/arm/segment_02/sensor"
ST1, ST3 = "/arm/segment_01/state", "/arm/segment_03/state"


def _seg(on_rogue="fault", recover=3):
    c = SegmentCore(SegmentLaw(KW, KV, 2, 3), DT, bands=BANDS, recover_steps=recover, on_rogue=on_rogue)
    assert c.on_roster(roster_text(3, {S2: {"s2"}, ST1: {"g1"}, ST3: {"g3"}}, {})) == ()
    return c


def _listing(extra=None):
    lst = {S2: [("s2", "/arm/beam_simulator")], ST1: [("g1", "/arm/segment_01")], ST3: [("g3", "/arm/segment_03")]}
    for t, g in (extra or {}).items():
        lst[t] = lst[t] + [(g, "/arm/segment_03")]    # a stranger may take any node name
    return lst


def _step(c, k, neighbours=(1, 3)):
    c.on_sensor(["segment_02"], [1.0], [0.0], [], k * DT, 0.0)
    for j in neighbours:
        c.on_neighbour(j, [f"segment_{j:02d}"], [0.5], [0.0], [], k * DT)
    return c.try_command()[0]


def _rogue_on(c, topic, t0=0.0):
    c.on_graph(_listing({topic: "ee"}), t0)
    return c.on_graph(_listing({topic: "ee"}), t0 + PERSIST_S + 0.1)


def test_a_rogue_on_a_neighbours_state_topic_makes_it_lost_until_it_leaves():
    c = _seg(recover=2)
    assert _step(c, 0).mode == "nominal"
    notes = _rogue_on(c, ST3)
    assert any(n.kind == "rogue" and ST3 in n.text and "ee" in n.text and "/arm/segment_03" in n.text
               for n in notes)
    assert c.mode == "right_lost" and c.blocked == {3}
    # the state of 3 is not used (it could be the stranger's), nor waited for
    out = _step(c, 1)
    assert out.mode == "right_lost" and c.rogue_dropped == 1
    level, msg, values = c.diagnostic()
    assert level == 1 and "rogue" in msg and dict(values)["rogues"] == "1"
    # it leaves: 3 is trusted again and back after recover_steps on-time steps
    notes = c.on_graph(_listing(), 10.0)
    assert any("has left" in n.text for n in notes) and c.blocked == set()
    assert _step(c, 2).mode == "right_lost"
    assert _step(c, 3).mode == "nominal"
    st = c.stats()
    assert [(r["topic"], r["gid"], r["action"]) for r in st["rogues"]] == [(ST3, "ee", "neighbour_lost")]
    assert st["rogues"][0]["left_s"] == pytest.approx(0.01)     # it left during step 1


def test_a_rogue_on_the_own_sensor_topic_stops_the_commands():
    c = _seg()
    assert _step(c, 0) is not None
    _rogue_on(c, S2)
    assert c.sensor_blocked
    assert _step(c, 1) is None and _step(c, 2) is None and c.rogue_skipped == 2
    c.on_graph(_listing(), 10.0)
    assert not c.sensor_blocked and _step(c, 3) is not None


def test_with_log_the_segment_only_reports():
    c = _seg("log")
    _step(c, 0)
    notes = _rogue_on(c, ST3)
    assert any(n.kind == "rogue" and "logged only" in n.text for n in notes)
    assert c.blocked == set() and c.mode == "nominal" and _step(c, 1).mode == "nominal"
    assert c.stats()["rogues"][0]["action"] == "logged"


def test_a_malformed_roster_is_ignored_with_a_notice():
    c = SegmentCore(SegmentLaw(KW, KV, 2, 3), DT)
    (note,) = c.on_roster("garbage")
    assert note.kind == "roster" and "not JSON" in note.text and not c.rogue_watch.known()


# -- what the simulator's core does ------------------------------------------------------------
def _sim(on_rogue="fault"):
    from sim.beam import state_space
    from sim.params import ModelSpec
    from sim.simulate import paper_initial_condition, zoh
    spec = ModelSpec(n=4)
    A, B, _, _ = state_space(spec)
    core = SimulatorCore(*zoh(A, B, 0.01), paper_initial_condition(spec), dt_ns=DT, mode="lockstep", timeout=1.0,
                         total_steps=None, kick_segment=4, kick_amplitude=0.1, w_max=10.0, on_rogue=on_rogue)
    for i in range(1, 5):
        f = ready_frame("", {"state": f"{i}a", "command": f"{i}c"})
        assert core.on_command(i, [f"segment_{i:02d}"], [], [], [], f, 0, 0.0) == ()
    core.start_watch()
    core.begin(0.0)
    return core


def _sim_listing(extra=()):
    lst = {f"/arm/segment_{i:02d}/command": [(f"{i}c", f"/arm/segment_{i:02d}")] for i in range(1, 5)}
    lst[CMD3_4] = lst[CMD3_4] + list(extra)
    return lst


from arm.simulator_core import SimulatorCore  # noqa: E402

CMD3_4 = "/arm/segment_03/command"


def _cmds(core, now):
    for i in range(1, 5):
        core.on_command(i, [f"segment_{i:02d}"], [], [], [1.0], "", core.k * DT, now)


def test_the_simulator_ignores_a_command_topic_with_a_rogue_and_zeroes_that_segment():
    core = _sim()
    assert core.roster.allowed[CMD3_4] == {"3c"} and core.roster_changed
    assert core.on_graph(_sim_listing([("ee", "/evil")]), 0.0) == ()
    notes = core.on_graph(_sim_listing([("ee", "/evil")]), PERSIST_S + 0.1)
    assert len(notes) == 1 and "ee" in notes[0].text and "u = 0" in notes[0].text
    _cmds(core, 3.0)
    assert core.command_steps.complete()                     # segment 3 is not waited for
    core.advance(3.0)
    assert core.rows()[-1].tolist() == [0, 0, 4, 0] and core.rogue_dropped == 1
    assert core.beam.arrays(0.01)["u"][-1][2] == 0.0
    core.begin(3.0)
    core.on_graph(_sim_listing(), 3.5)           # the stranger left
    _cmds(core, 3.6)
    core.advance(3.6)
    assert core.rows()[-1].tolist() == [0, 0, 0, 0]
    c = core.counters()
    assert [(r["topic"], r["gid"], r["node"], r["action"]) for r in c["rogues"]] == \
        [(CMD3_4, "ee", "/evil", "ignored_command")]
    assert c["rogues"][0]["left_s"] == pytest.approx(0.01)


def test_a_respawned_segment_re_announces_without_an_alarm():
    core = _sim()
    f = ready_frame("", {"state": "3a2", "command": "3c2"})
    (note,) = core.on_command(3, ["segment_03"], [], [], [], f, 0, 1.0)
    assert note.kind == "roster" and "3c -> 3c2" in note.text
    assert core.roster.retired == {CMD3_4: {"3c"}, "/arm/segment_03/state": {"3a"}}
    both = _sim_listing([("3c2", "/arm/segment_03")])
    assert "/arm/segment_03/state" in core.watched_topics()
    for t in range(10):
        assert core.on_graph(both, float(t)) == ()
    assert CMD3_4 in core.roster.retired          # the old writer still lingers
    gone = {**_sim_listing(), CMD3_4: [("3c2", "/arm/segment_03")], "/arm/segment_03/state": []}
    core.on_graph(gone, 20.0)
    assert core.roster.retired == {} and core.watch.rogues == []


def test_with_log_the_simulator_keeps_using_the_topic():
    core = _sim("log")
    core.on_graph(_sim_listing([("ee", "/evil")]), 0.0)
    core.on_graph(_sim_listing([("ee", "/evil")]), 2.5)
    assert core.command_steps.blocked == set()
    _cmds(core, 3.0)
    core.advance(3.0)
    assert core.rows()[-1].tolist() == [0, 0, 0, 0]
    assert core.counters()["rogues"][0]["action"] == "logged"


def test_the_node_name_is_the_newest_the_graph_gave():
    w = _watch()
    w.observe({CMD3: [("ee", "?/?")]}, 0.0, 0.0)               # the writer is known before its node
    (r,), _ = w.observe({CMD3: [("ee", "/stranger")]}, 2.5, 0.5)
    assert r.node == "/stranger" and r.first_seen_s == 0.0
    w.observe({CMD3: [("ee", "/renamed")]}, 3.0, 0.6)
    assert w.records()[0]["node"] == "/renamed"


# -- the graph look (soft_arm.rogue_graph.GraphLook, fed a stand-in for the node's graph API) ------
class _Info:
    def __init__(self, gid, name):
        self.endpoint_gid, self.node_name, self.node_namespace = list(bytes.fromhex(gid)), name, "/"


class _Graph:
    def __init__(self, writers):
        self.writers = writers           # topic -> [(gid, name)]
        self.listed = []

    def count_publishers(self, topic):
        return len(self.writers.get(topic, []))

    def get_publishers_info_by_topic(self, topic):
        self.listed.append(topic)
        return [_Info(g, nm) for g, nm in self.writers.get(topic, [])]


def test_graph_look_lists_what_changed_at_once_and_the_rest_in_turn():
    from soft_arm.rogue_graph import GraphLook
    topics = [f"/t{i}" for i in range(6)]
    g = _Graph({t: [("aa", "seg")] for t in topics})
    look = GraphLook(g, per_look=2)
    assert look(topics)["/t3"] == [("aa", "/seg")] and len(g.listed) == 6      # first look: everything
    g.listed.clear()
    look(topics)
    assert len(g.listed) == 2                                                     # then two in turn
    g.writers["/t5"] = [("aa", "seg"), ("ee", "stranger")]                       # a stranger joins
    g.listed.clear()
    out = look(topics)
    assert "/t5" in g.listed and out["/t5"] == [("aa", "/seg"), ("ee", "/stranger")]
    # a writer replaced within one look keeps the count: seen when its turn comes
    g.writers["/t1"] = [("ff", "stranger")]
    seen = [look(topics)["/t1"] for _ in range(3)]
    assert ("ff", "/stranger") in seen[-1]
