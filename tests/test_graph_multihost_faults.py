"""Network faults across three test hosts: a segments host's link goes down mid-run and comes back.

Lockstep, N = 10: host ``b`` (segments 6-10) loses its link for about 4 s of wall time. The
simulator keeps stepping (those segments' commands zero after the command timeout, segment 5
falls back), the recorder on the simulator host loses nothing of the other hosts, and the
summary names the lost segments and when they left and came back. Five adjacent dead segments
are beyond any certificate: the run completes, and stability is reported, not promised.
Skipped with a one-line reason where namespaces cannot be made. A leased domain (``domain_id``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import yaml

from graph_fixtures import synthesized_gains
from spawner.netns import available

ROOT = Path(__file__).resolve().parents[1]
_WHY = available()
pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(400),
              pytest.mark.skipif(bool(_WHY), reason=f"test hosts need network namespaces: {_WHY}")]

# The graph probe looks for other machines' arms on the domain: not the subject here.
NO_PROBE = ["--probe-timeout", "0"]


# The 10.213.X.0/24 subnet is this module's own (fixed namespace names, one netns module at a time);
# X is not the DDS domain, which is leased (the domain_id fixture) and written into the plan.
def test_a_segments_host_link_goes_down_and_comes_back(tmp_path, domain_id):
    from spawner.netns import run_plan
    gains = synthesized_gains(10)
    d = {"n": 10, "hosts": {"sim": {"address": "10.213.74.1", "simulator": True, "recorder": True},
                            "a": {"address": "10.213.74.2", "segments": "1-5"},
                            "b": {"address": "10.213.74.3", "segments": "6-10"}},
         "domain_id": domain_id, "gains": str(gains), "duration": 30.0, "host_lost_timeout": 15.0}
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump(d, sort_keys=False))
    out = tmp_path / "run"

    def during(hosts, procs):
        t_end = time.monotonic() + 120
        while not (out / "sim" / "started.json").exists() and time.monotonic() < t_end:
            time.sleep(0.2)
        time.sleep(3.0)
        hosts.set_link("b", False)
        time.sleep(4.0)
        hosts.set_link("b", True)
    r = run_plan(plan, out, order=["sim", "a", "b"], spawn_args=NO_PROBE, on_running=during)
    assert r["status"] == {"sim": 0, "a": 0, "b": 0}, r
    assert r["left_running"] == {"sim": 0, "a": 0, "b": 0}, r
    s = json.loads((out / "sim" / "summary.json").read_text())
    assert s["status"] == "completed", s["status"]
    lost = {o["segment"] for o in s["segment_outages"]}
    assert lost == set(range(6, 11)), s["segment_outages"]
    for o in s["segment_outages"]:
        assert o["back_at_s"] is not None and o["back_at_s"] > o["lost_at_s"] > 0, o
    assert s["segments_lost"] == list(range(6, 11)) and s["settling_status"] in ("settled", "not settled", "unstable")
    # The recorder (on the simulator host) lost nothing: what it records by default comes from the
    # simulator, but for /diagnostics (counted only).
    rec = json.loads((out / "sim" / "recorder.json").read_text())
    assert rec["total_gaps"] == 0 and rec["received"]["/arm/joint_states"] == s["steps"] + 1, rec["gaps"]
    # Segment 5 (host a) used its fallback row while 6 was gone, and its nominal row again after.
    st5 = json.loads((out / "a" / "stats" / "segment_05.json").read_text())
    assert st5["switches"] >= 2 and st5["mode_steps"].get("right_lost", 0) > 0 and st5["mode"] == "nominal", st5
