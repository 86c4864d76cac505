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
