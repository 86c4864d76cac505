"""The ``ros2`` daemon: keyed by what decides the view, complete, quick, and gone when told.

Every command runs as its own process (``python -m ros2lite``), with the environment the
spawner hands to clients and a private daemon directory, against one 10-segment arm (on a
leased domain, ``--respawn``). Each test's daemons are stopped in teardown; no process is left behind.
"""

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common.procs import process_alive  # noqa: E402
from graph_fixtures import domain_lease, node_env, spawned_arm  # noqa: E402
from common.pythonpath import child_pythonpath  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

N = 10
NODES = ["/arm/beam_simulator", "/arm/recorder"] + [f"/arm/segment_{i:02d}" for i in range(1, N + 1)]
LEASE_S = 20.0        # Fast DDS's default participant lease duration


def test_key_follows_what_decides_the_view_and_nothing_else(tmp_path):
    """Domain, RMW, discovery range and profile contents change the key; the profile's path does not."""
    from ros2lite.daemon import daemon_key
    a, b = tmp_path / "a.xml", tmp_path / "b.xml"
    a.write_text("<dds/>")
    b.write_text("<dds/>")
    # daemon_key is a pure function of these values: the domain ids 63 and 64 are data, no DDS runs
    base = {"ROS_DOMAIN_ID": "63", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTRTPS_DEFAULT_PROFILES_FILE": str(a)}
    k = daemon_key(base)
    assert len(k) == 16 and int(k, 16) >= 0
    assert daemon_key({**base, "FASTRTPS_DEFAULT_PROFILES_FILE": str(b)}) == k
    assert daemon_key({**base, "PATH": "/elsewhere"}) == k
    for change in ({"ROS_DOMAIN_ID": "64"}, {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
                   {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, {"ROS_STATIC_PEERS": "10.0.0.2"}):
        assert daemon_key({**base, **change}) != k, change
    b.write_text("<dds><profiles/></dds>")
    assert daemon_key({**base, "FASTRTPS_DEFAULT_PROFILES_FILE": str(b)}) != k


@pytest.fixture(scope="module")
def arm():
    with spawned_arm(n=N, mode="lockstep", duration=0, extra_args=("--respawn", "--no-plot")) as h:
        assert h.proc.poll() is None, h.output()
        yield h


@pytest.fixture
def ddir():
    """A private daemon directory; every daemon started in it is stopped afterwards."""
    d = tempfile.mkdtemp(prefix="ros2lite-daemon-test-")
    yield Path(d)
    for info in Path(d).glob("daemon-*.json"):
        try:
            pid = json.loads(info.read_text())["pid"]
        except (OSError, ValueError, KeyError):
            continue
        sock = info.with_suffix(".sock")
        if sock.exists():
            sock.unlink()               # a daemon ends when its socket file is removed
        for _ in range(100):
            if not process_alive(pid):
                break
            time.sleep(0.05)
        else:
            os.kill(pid, signal.SIGKILL)
    import shutil
    shutil.rmtree(d, ignore_errors=True)




def _env(arm, ddir, **extra):
    env = {**node_env(), **arm.env, "ROS2LITE_NO_DELEGATE": "1", "ROS2LITE_DAEMON_DIR": str(ddir)}
    env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
    env.update(extra)
    return env


def _ros2(env, *argv, timeout=90):
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "ros2lite", *argv], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=timeout)
    return r, time.monotonic() - t0


def _daemons(ddir):
    return sorted(p.name for p in Path(ddir).glob("daemon-*.sock"))


def test_first_listing_is_complete_and_repeats_answer_quickly(arm, ddir):
    """The first node list starts the daemon and is complete; repeats are the same and much quicker."""
    env = _env(arm, ddir)
    r, t_first = _ros2(env, "node", "list")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == NODES
    assert len(_daemons(ddir)) == 1
    times = []
    for _ in range(3):
        r, t = _ros2(env, "node", "list")
        assert r.stdout.split() == NODES, r.stdout
        times.append(t)
    r2, _ = _ros2(env, "topic", "list", "-t")
    assert f"/arm/segment_{N:02d}/state [sensor_msgs/msg/JointState]" in r2.stdout.splitlines()
    r3, _ = _ros2(env, "service", "type", "/arm/beam_simulator/kick")
    assert r3.stdout.strip() == "std_srvs/srv/Trigger"
    r4, _ = _ros2(env, "topic", "type", "/arm/no_such_topic")
    assert r4.returncode == 1 and r4.stdout == ""
    # A direct listing waits for discovery to settle (3.5 s at least); the daemon's view is warm.
    assert statistics.median(times) < t_first and statistics.median(times) < 3.5, (t_first, times)
    r, _ = _ros2(env, "daemon", "status")
    assert r.returncode == 0 and "is running" in r.stdout
    r, _ = _ros2(env, "daemon", "stop")
    assert r.stdout.strip() == "The daemon has been stopped"
    assert _daemons(ddir) == []
    r, _ = _ros2(env, "daemon", "status")
    assert r.returncode == 1 and "not running" in r.stdout


def test_no_daemon_bypasses_it_and_another_domain_gets_its_own(arm, ddir):
    """--no-daemon lists the same without starting one; a different domain starts a second daemon."""
    env = _env(arm, ddir)
    r, _ = _ros2(env, "node", "list", "--no-daemon")
    assert r.returncode == 0 and r.stdout.split() == NODES
    assert _daemons(ddir) == []
    r, _ = _ros2(env, "node", "list")
    assert r.stdout.split() == NODES
    sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "soft_arm"))
    from soft_arm.dds import client_env, write_profile
    # Another domain with its own loopback profile (the arm's profile names the arm's ports as
    # initial peers, which would reach the arm whatever the domain id says).
    with domain_lease() as free:
        prof = write_profile(Path(ddir) / "other.xml", free, 16)
        other = _env(arm, ddir, **client_env(prof, free))
        r, _ = _ros2(other, "node", "list")
    assert r.returncode == 0 and r.stdout.split() == []   # nothing runs on that domain
    assert len(_daemons(ddir)) == 2


def test_daemon_ends_after_its_idle_time(arm, ddir):
    """With ROS2LITE_DAEMON_IDLE_S=2 the daemon is gone a few seconds after its last request."""
    env = _env(arm, ddir, ROS2LITE_DAEMON_IDLE_S="2")
    r, _ = _ros2(env, "daemon", "start")
    assert r.stdout.strip() == "The daemon has been started", r.stderr
    r, _ = _ros2(env, "daemon", "start")
    assert r.stdout.strip() == "The daemon is already running"
    t0 = time.monotonic()
    while _daemons(ddir) and time.monotonic() - t0 < 20:
        time.sleep(0.2)
    assert _daemons(ddir) == []


def test_killed_node_leaves_within_the_lease_and_a_respawned_segment_is_listed_once(arm, ddir):
    """SIGKILLed nodes: a plain one leaves the listing within the lease; a respawned segment shows once."""
    env = _env(arm, ddir)
    r, _ = _ros2(env, "node", "list")
    assert r.stdout.split() == NODES
    script = textwrap.dedent("""
        import rclpy
        from std_msgs.msg import String
        rclpy.init()
        n = rclpy.create_node("doomed", namespace="/arm")
        n.create_publisher(String, "/arm/doomed/out", 10)
        print("up", flush=True)
        rclpy.spin(n)
    """)
    extra = subprocess.Popen([sys.executable, "-c", script], env={**node_env(), **arm.env}, stdout=subprocess.PIPE,
                             text=True, start_new_session=True)
    try:
        assert extra.stdout.readline().strip() == "up"
        t0 = time.monotonic()
        while "/arm/doomed" not in _ros2(env, "node", "list")[0].stdout.split():
            assert time.monotonic() - t0 < 30, "the new node never appeared"
        pid = arm.spawn_state()["pids"]["segment_05"]
        starts = arm.spawn_state()["starts"]["segment_05"]
        os.kill(extra.pid, signal.SIGKILL)
        extra.wait()
        os.kill(pid, signal.SIGKILL)
        t_kill = time.monotonic()
        gone_after = None
        listings = []
        while time.monotonic() - t_kill < LEASE_S + 10:
            r, _ = _ros2(env, "node", "list")
            names = r.stdout.split()
            listings.append(names)
            if gone_after is None and "/arm/doomed" not in names:
                gone_after = time.monotonic() - t_kill
            if (gone_after is not None and arm.spawn_state()["starts"]["segment_05"] > starts
                    and "/arm/segment_05" in names):
                break
            time.sleep(0.5)
    finally:
        if extra.poll() is None:
            extra.kill()
            extra.wait()
    assert gone_after is not None and gone_after <= LEASE_S + 3.0, gone_after
    assert arm.spawn_state()["starts"]["segment_05"] > starts, "the spawner did not respawn segment 5"
    # After it is back, and for the rest of the lease of its killed predecessor: listed once.
    t_end = t_kill + LEASE_S + 2.0
    while True:
        r, _ = _ros2(env, "node", "list")
        names = r.stdout.split()
        assert names == NODES, (names, "WARNING" in r.stderr)
        if time.monotonic() > t_end:
            break
        time.sleep(1.0)


def test_warm_daemon_lists_every_node_of_a_graph_right_after_it_starts(ddir, domain_id):
    """A daemon running before an arm starts lists all of the arm's nodes as soon as it runs."""
    sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "soft_arm"))
    from soft_arm.dds import client_env, participants_for, write_profile
    domain, n = domain_id, 4
    # The spawner writes this same profile for the arm (soft_arm.dds), so the daemon's key is the arm's.
    with tempfile.TemporaryDirectory(prefix="softarm-daemon-warm-") as tmp:
        out = Path(tmp) / "run"
        out.mkdir()
        prof = write_profile(out / "fastdds.xml", domain, participants_for(1 + n))
        env = {**node_env(), **client_env(prof, domain), "ROS2LITE_NO_DELEGATE": "1", "ROS2LITE_DAEMON_DIR": str(ddir)}
        env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
        r, _ = _ros2(env, "node", "list")
        assert r.returncode == 0 and r.stdout.split() == []
        (out / "fastdds.xml").unlink()   # the spawner wants a new or empty run directory
        out.rmdir()
        with spawned_arm(n=n, domain_id=domain, mode="lockstep", duration=0, out_dir=out,
                         extra_args=("--no-plot",)) as arm:
            assert arm.proc.poll() is None
            assert (out / "fastdds.xml").read_bytes() == prof_bytes(domain, n)
            r, _ = _ros2(env, "node", "list")
        assert r.stdout.split() == (["/arm/beam_simulator", "/arm/recorder"]
                                    + [f"/arm/segment_{i:02d}" for i in range(1, n + 1)])
        assert len(_daemons(ddir)) == 1, "the arm's profile gave another key"


def prof_bytes(domain, n):
    from soft_arm.dds import participants_for, profile_xml
    return profile_xml(domain, participants_for(1 + n)).encode()
