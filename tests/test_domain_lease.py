"""Domain leases for tests and benchmarks (``soft_arm.domain.lease_domain``): ids in turn, never shared."""

from __future__ import annotations

import pytest

from soft_arm import domain as dm


@pytest.fixture(autouse=True)
def _own_lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("SOFTARM_LOCK_DIR", str(tmp_path))


def test_leases_go_in_turn_and_wrap_after_release():
    a = dm.lease_domain(10, 12)
    b = dm.lease_domain(10, 12)
    assert (a.domain_id, b.domain_id) == (10, 11)
    a.release(), b.release()
    c = dm.lease_domain(10, 12)          # not the lowest free (10): the next in turn
    assert c.domain_id == 12
    c.release()
    assert dm.lease_domain(10, 12).domain_id == 10     # wrapped


def test_a_held_lease_or_a_running_arm_is_skipped_and_all_taken_is_an_error():
    held = dm.lease_domain(20, 22)
    arm = dm.DomainLock(21)
    assert arm.try_acquire()
    assert dm.lease_domain(20, 22).domain_id == 22
    with pytest.raises(dm.DomainBusyError, match=r"\[20, 22\]"):
        dm.lease_domain(20, 22)
    arm.release()
    assert dm.lease_domain(20, 22).domain_id == 21
    held.release()


def test_an_unreadable_turn_file_starts_at_the_first_id(tmp_path):
    (tmp_path / f"lease-{dm._netns()}-next").write_text("garbage")
    assert dm.lease_domain(5, 7).domain_id == 5
