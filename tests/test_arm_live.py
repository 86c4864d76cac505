"""The scene and the status the live view shows (``arm.live``), without ROS."""

import json

import pytest

from arm.live import (NO_COMMAND, SCENE_SCHEMA, STATUS_SCHEMA, StatusBoard, scene_update, segment_colour,
                      segment_of_name)


def test_colour_runs_from_blue_through_white_to_red_and_saturates():
    """-u_scale is blue, 0 white, +u_scale red; beyond the scale it saturates; no command is grey."""
    assert segment_colour(0.0, 10.0) == {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
    assert segment_colour(10.0, 10.0) == {"r": 1.0, "g": 0.0, "b": 0.0, "a": 1.0}
    assert segment_colour(-25.0, 10.0) == {"r": 0.0, "g": 0.0, "b": 1.0, "a": 1.0}
    assert segment_colour(5.0, 10.0)["g"] == pytest.approx(0.5)
    assert segment_colour(None, 10.0) == NO_COMMAND
    assert segment_colour(float("nan"), 10.0) == NO_COMMAND


def test_scene_is_a_chain_of_n_segments_with_the_dead_marked():
    """One line per segment, each from the previous node to its own; a dead one is grey with a cube and text."""
    pts = [(0.0, 0.0, 0.0), (0.25, 0.1, 0.0), (0.5, 0.2, 0.0), (0.75, 0.3, 0.0)]
    up = scene_update(pts, [1.0, None, -3.0], [2], thickness=0.01, u_scale=10.0, t_ns=1_230_000_000)
    ent, = up["entities"]
    assert ent["timestamp"] == {"sec": 1, "nsec": 230_000_000} and ent["frame_id"] == "arm_base"
    assert [ln["points"] for ln in ent["lines"]] == [
        [{"x": a[0], "y": a[1], "z": a[2]}, {"x": b[0], "y": b[1], "z": b[2]}] for a, b in zip(pts, pts[1:])]
    assert ent["lines"][0]["color"] == segment_colour(1.0, 10.0)
    assert ent["lines"][1]["color"]["r"] == pytest.approx(0.25)      # dead: dark grey, not "no command"
    assert ent["lines"][2]["color"] == segment_colour(-3.0, 10.0)
    assert len(ent["cubes"]) == 1 and ent["texts"][0]["text"] == "segment 2 dead"
    assert ent["cubes"][0]["pose"]["position"]["x"] == pytest.approx(0.375)
    json.dumps(up)
    assert set(up) <= set(SCENE_SCHEMA["properties"])
    assert set(ent) <= set(SCENE_SCHEMA["properties"]["entities"]["items"]["properties"])


def test_status_counts_diagnostics_and_spots_a_silent_segment():
    """Step from /clock, late/missing summed from /diagnostics, dead from an ERROR status or a silent command."""
    b = StatusBoard(4, 10_000_000, dead_after_s=1.0)
    st = b.status(0.0)
    assert set(st) == set(STATUS_SCHEMA["properties"])
    assert st["step"] is None and st["late"] is None and st["dead_segments"] == []
    b.on_clock(5_220_000_000)
    b.on_diagnostics([("/arm/segment_01: lockstep", b"\x00", "ok", "", {"late": "2", "missing": "1"}),
                      ("/arm/segment_03: lockstep", b"\x02", "neighbour silent", "",
                       {"late": "3", "mode": "degraded"})])
    b.watch_commands(0.0)
    for t in (0.5, 1.0, 1.5, 2.0):
        for i in (1, 2, 3):
            b.on_command(i, 0.1 * i, t)
    st = b.status(2.1)
    assert st["step"] == 522 and st["sim_time_s"] == pytest.approx(5.22)
    assert (st["late"], st["missing"]) == (5, 1)
    assert st["dead_segments"] == [3, 4]          # 3 says so (ERROR), 4 has sent nothing for 2.1 s
    assert st["fallback_modes"] == {"3": "degraded"}
    assert st["sources"] == ["/clock", "/diagnostics", "commands"]
    assert b.commands == [pytest.approx(0.1), pytest.approx(0.2), pytest.approx(0.3), None]
    assert b.dead(10.0) == [3]                    # everyone silent: the arm is paused, not dead
    assert segment_of_name("/arm/segment_07") == 7 and segment_of_name("simulator") is None
