"""The spawner removes only the /dev/shm files its own processes made.

/dev/shm is one directory for every network namespace of the machine (test hosts, other arms):
a Fast DDS-like file another process creates while the arm runs, and that nobody maps, must
survive the spawner's cleanup; the files the arm's processes mapped are gone afterwards. One
host, lockstep, N = 4. Domain 82.
"""

from __future__ import annotations

import os
import secrets
import time

import pytest

from graph_fixtures import spawned_arm
from spawner.supervise import ShmTracker, _shm_paths_of, shm_companions, shm_snapshot

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]


def test_shm_companions_follow_fast_dds_naming():
    assert shm_companions("fastrtps_port7411") == {"fastrtps_port7411", "fastrtps_port7411_el",
                                                   "fastrtps_port7411_sl", "sem.fastrtps_port7411_mutex"}
    assert shm_companions("sem.fastrtps_port7411_mutex") == shm_companions("fastrtps_port7411_el")


def test_a_foreign_unmapped_file_survives_and_the_arms_own_files_go(tmp_path):
    foreign = f"/dev/shm/fastrtps_testforeign_{secrets.token_hex(6)}"
    mapped = set()
    before = shm_snapshot()      # a file left by an earlier run may be mapped again: not the arm's own
    try:
        with spawned_arm(n=4, duration=6.0, out_dir=tmp_path / "run",
                         extra_args=("--no-plot",)) as arm:
            assert arm.running(), arm.output()
            with open(foreign, "wb") as f:     # made during the run by a process that is not the arm's
                f.write(b"\0" * 4096)
            pids = [p for p in arm.spawn_state().get("pids", {}).values() if p]
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end:
                for pid in pids:
                    mapped |= {p.removeprefix("/dev/shm/") for p in _shm_paths_of(pid)
                               if "fastrtps" in p or "fastdds" in p}
                time.sleep(0.5)
            rc = arm.wait(120)
        assert rc == 0, arm.output()
        s = arm.summary()
        assert os.path.exists(foreign), "the spawner removed a file its processes never mapped"
        assert mapped, "the arm's processes mapped no Fast DDS file (shared memory is on in one-host runs)"
        # The arm's own files are gone, except one that another process (another arm on this machine)
        # still maps: a port file is shared by every participant of a domain.
        from spawner.supervise import _shm_in_use
        used = {p.removeprefix("/dev/shm/") for p in _shm_in_use()}
        left = sorted(f for f in mapped - before if os.path.exists(f"/dev/shm/{f}") and f not in used)
        assert left == [], left
        assert s["shm_files_removed"] >= 1, s["shm_files_removed"]
    finally:
        if os.path.exists(foreign):
            os.unlink(foreign)


def test_the_tracker_takes_only_files_that_appeared_and_that_its_processes_held(tmp_path):
    pre = f"/dev/shm/fastrtps_testpre_{secrets.token_hex(6)}"
    mine = f"fastrtps_testmine_{secrets.token_hex(6)}"
    other = f"/dev/shm/fastrtps_testother_{secrets.token_hex(6)}"
    open(pre, "wb").close()
    try:
        t = ShmTracker()
        with open(f"/dev/shm/{mine}", "wb") as f:
            open(other, "wb").close()
            f.write(b"x")
            f.flush()
            t.watch([os.getpid(), None])           # this process holds `mine` open
            assert mine in t.seen and "fastrtps_testother" not in " ".join(t.seen)
            assert t.clean() == []                 # still held open: not removed
        open(f"/dev/shm/{mine}_el", "wb").close()  # a companion, never seen open
        assert t.clean() == sorted([mine, f"{mine}_el"])
        assert os.path.exists(pre) and os.path.exists(other)
    finally:
        for p in (pre, other, f"/dev/shm/{mine}", f"/dev/shm/{mine}_el"):
            if os.path.exists(p):
                os.unlink(p)
