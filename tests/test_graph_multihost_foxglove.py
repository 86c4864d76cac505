"""The Foxglove bridge on a segments host of a plan, seen from inside that host's namespace.

Three test hosts: ``sim`` (simulator, recorder), ``a`` (segments 1-5, and the bridge: the plan's
``foxglove`` key), ``b`` (segments 6-10). A plain WebSocket client (``test_live_foxglove.Client``,
the protocol's own frames) runs inside host a's namespace (``ip netns exec``) and must get an
advertise of every segment topic of all three hosts and a state message of segment 8, which runs
on host b: the bridge uses host a's DDS profile (its plan address), not loopback. Real time at
50 Hz (hand-made gains written for 50 Hz); the run goes on until the client is done (plan duration
0) and then the simulator host is stopped, as an operator would (the segment hosts follow). Skipped
with a one-line reason where namespaces cannot be made. A leased domain (``domain_id``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from graph_fixtures import gains_for, node_env
from spawner.netns import available

ROOT = Path(__file__).resolve().parents[1]
_WHY = available()
pytest.importorskip("websockets")
pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(400),
              pytest.mark.skipif(bool(_WHY), reason=f"test hosts need network namespaces: {_WHY}")]

# The graph probe looks for other machines' arms on the domain: not the subject here; nor is the
# ros2 daemon a run until stopped starts.
SPAWN_ARGS = ["--skip-check", "--no-plot", "--probe-timeout", "0", "--no-daemon"]

# Inside the namespace: connect, wait for the topics, subscribe to segment 8's state, print one JSON line.
CLIENT = textwrap.dedent("""
    import asyncio, json, sys, time
    sys.path.insert(0, sys.argv[1])
    from test_live_foxglove import Client
    url, want, topic = sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]

    async def main():
        c = await Client.connect(url)
        await c.pump(until=lambda: all(t in c.channels for t in want), timeout=40)
        out = {"channels": sorted(c.channels), "messages": 0, "encoding": None}
        if topic in c.channels:
            out["encoding"] = c.channels[topic]["encoding"]
            subs = await c.subscribe([topic])
            await c.pump(until=lambda: len(c.data.get(0, [])) >= 3, timeout=20)
            got = c.data.get(0, [])
            out["messages"] = len(got)
            out["payload"] = got[-1][1].hex() if got else None
        await c.close()
        print(json.dumps(out), flush=True)

    asyncio.run(main())
""")


def _gains_50hz() -> Path:
    from sim.params import ModelSpec
    spec = ModelSpec(n=10)
    out = Path(tempfile.gettempdir()) / f"softarm-test-gains-{os.getuid()}" / f"handmade_n10_50hz_{spec.hash[7:19]}"
    return gains_for(10, out, rate_hz=50.0)


# The 10.213.X.0/24 subnet is this module's own (fixed namespace names, one netns module at a time);
# X is not the DDS domain, which is leased (the domain_id fixture) and written into the plan.
def test_the_bridge_on_a_segments_host_sees_every_host(tmp_path, domain_id):
    from spawner.netns import run_plan
    d = {"n": 10, "hosts": {"sim": {"address": "10.213.81.1", "simulator": True, "recorder": True},
                            "a": {"address": "10.213.81.2", "segments": "1-5", "foxglove": "10.213.81.2:0"},
                            "b": {"address": "10.213.81.3", "segments": "6-10"}},
         "mode": "realtime", "rate": 50.0, "duration": 0, "domain_id": domain_id, "gains": str(_gains_50hz())}
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump(d, sort_keys=False))
    out = tmp_path / "run"
    want = [f"/arm/segment_{i:02d}/{k}" for i in range(1, 11) for k in ("sensor", "state", "command")]
    seen = {}

    def during(hosts, procs):
        t_end = time.monotonic() + 150
        while not ((out / "sim" / "started.json").exists() and (out / "a" / "foxglove.json").exists()):
            assert time.monotonic() < t_end, "the run or the bridge never started"
            time.sleep(0.2)
        seen["port_file"] = json.loads((out / "a" / "foxglove.json").read_text())
        r = subprocess.run(hosts.exec_argv("a", [sys.executable, "-c", CLIENT, str(ROOT / "tests"),
                                                 seen["port_file"]["url"], json.dumps(want),
                                                 "/arm/segment_08/state"]),
                           env=node_env(), capture_output=True, text=True, timeout=120, cwd=ROOT)
        seen["client"] = r
        seen["running_while_watched"] = not (out / "sim" / "summary.json").exists()
        procs["sim"].send_signal(signal.SIGINT)      # the end of the run: the segment hosts follow
    r = run_plan(plan, out, order=["sim", "a", "b"], spawn_args=SPAWN_ARGS, on_running=during)
    assert r["status"] == {"sim": 0, "a": 0, "b": 0}, r
    assert r["left_running"] == {"sim": 0, "a": 0, "b": 0}, r
    assert seen["running_while_watched"]
    assert json.loads((out / "sim" / "summary.json").read_text())["status"] == "completed"
    assert seen["port_file"]["host"] == "10.213.81.2", seen["port_file"]
    assert not (out / "sim" / "foxglove.json").exists() and not (out / "b" / "foxglove.json").exists()
    c = seen["client"]
    assert c.returncode == 0, c.stderr[-2000:]
    got = json.loads(c.stdout.strip().splitlines()[-1])
    missing = [t for t in want if t not in got["channels"]]
    assert missing == [], (missing, got["channels"])
    assert got["encoding"] == "cdr" and got["messages"] >= 3, got
    # The payload is segment 8's JointState (CDR): its name field says so.
    assert b"segment_08" in bytes.fromhex(got["payload"]), got["payload"]
    console = (out / "a.console.log").read_text()
    assert "foxglove: ws://10.213.81.2:" in console, console[-2000:]
