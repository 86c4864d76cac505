"""The summary's outages: which segments were lost and when, from run.npz's rows."""

import numpy as np

from arm.degraded import ROW_CODES
from spawner.summary import outages


def test_outages_name_the_segment_and_the_sim_times():
    rows = np.zeros((10, 3), dtype=np.int8)
    rows[2:5, 1] = ROW_CODES["zero"]
    rows[8:, 2] = ROW_CODES["zero"]
    rows[6, 0] = ROW_CODES["zero"]          # one late step: not an outage
    rows[3, 0] = ROW_CODES["reused"]        # real time reuse: not an outage
    assert outages(rows, 0.01) == [
        {"segment": 2, "lost_at_s": 0.02, "back_at_s": 0.05, "steps": 3},
        {"segment": 3, "lost_at_s": 0.08, "back_at_s": None, "steps": 2}]
    assert outages(rows, 0.01, min_steps=1)[0] == {"segment": 2, "lost_at_s": 0.02, "back_at_s": 0.05, "steps": 3}
    assert outages(np.zeros((5, 4), dtype=np.int8), 0.01) == []


def test_the_progress_line_reads_the_simulators_progress_file(tmp_path, capsys):
    import json
    from spawner.progress import Progress
    f = tmp_path / "progress.json"
    pr = Progress()
    pr.show(f)                                            # no file yet: nothing shown
    assert capsys.readouterr().out == "" and not pr.shown
    f.write_text(json.dumps({"step": 100, "total_steps": 1000, "late_periods": 2, "overruns": 1,
                             "fallback_steps": 0, "wall": 10.0}))
    pr._at = 0.0                                          # once a second: the next second
    pr.show(f)
    out = capsys.readouterr().out
    assert out.startswith("\r\x1b[K") and "step 100 of 1000, late 2, overruns 1, fallback steps 0" in out
    f.write_text(json.dumps({"step": 200, "total_steps": 1000, "late_periods": 2, "overruns": 1,
                             "fallback_steps": 5, "wall": 11.0}))
    pr._at = 0.0
    pr.show(f)
    out = capsys.readouterr().out
    assert "step 200 of 1000, 100.0 steps/s" in out and "fallback steps 5, ETA 8 s" in out
    pr.clear()
    assert capsys.readouterr().out == "\r\x1b[K" and not pr.shown
