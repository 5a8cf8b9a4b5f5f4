"""The learner roster: whom the daemon syncs next, and how long it waits (plain numbers)."""

from __future__ import annotations

import pytest

from scheduler.learner.roster import MAX_SYNC_DOUBLINGS, LearnerRoster


def test_learners_up_take_turns_the_one_synced_longest_ago_first() -> None:
    roster = LearnerRoster(connect_timeout_s=10.0)
    assert roster.next_to_try() is None  # nobody up
    for name in ("b", "a", "c"):
        roster.came_up(name)
    assert roster.next_to_try() == "a"  # none tried yet: by name
    roster.sync_sent("a", now_wall_s=100.0)
    assert roster.next_to_try() is None  # one sync at a time
    assert roster.sync_missed() == "a"
    assert roster.next_to_try() == "b"
    roster.sync_sent("b", now_wall_s=200.0)
    roster.sync_dropped()
    assert roster.next_to_try() == "c"  # never tried beats tried
    roster.sync_sent("c", now_wall_s=300.0)
    roster.sync_dropped()
    assert roster.next_to_try() == "a"  # then the one tried longest ago
    roster.went("a")
    assert roster.next_to_try() == "b"


def test_each_unanswered_sync_doubles_that_learners_next_wait_up_to_16x() -> None:
    roster = LearnerRoster(connect_timeout_s=15.0)
    waits = []
    for k in range(MAX_SYNC_DOUBLINGS + 3):
        waits.append(roster.sync_sent("slow", now_wall_s=float(k)))
        assert roster.sync_missed() == "slow"
    assert waits == [15.0, 30.0, 60.0, 120.0, 240.0, 240.0, 240.0]
    assert roster.sync_sent("other", now_wall_s=10.0) == 15.0  # misses are per learner
    roster.sync_answered("other")
    assert roster.sync_sent("slow", now_wall_s=11.0) == 240.0
    roster.sync_answered("slow")  # answered: back to the plain timeout
    assert roster.sync_sent("slow", now_wall_s=12.0) == 15.0


def test_a_dropped_sync_is_not_a_miss() -> None:
    roster = LearnerRoster(connect_timeout_s=5.0)
    roster.sync_sent("a", now_wall_s=0.0)
    roster.sync_dropped()  # lost for another reason, or refused
    assert roster.syncing is None
    assert roster.sync_missed() is None  # nothing was out: nothing counted
    assert roster.sync_sent("a", now_wall_s=1.0) == 5.0


def test_a_sync_is_stuck_after_its_wait_and_a_retry_due_after_the_timeout() -> None:
    roster = LearnerRoster(connect_timeout_s=5.0)
    roster.sync_sent("a", now_wall_s=100.0)
    assert not roster.stuck(105.0)
    assert roster.stuck(105.1)
    assert not roster.retry_due(200.0)  # a sync is out: no retry over it
    roster.sync_missed()
    assert not roster.stuck(200.0)
    roster.sync_sent("a", now_wall_s=200.0)  # waits 10 s now
    assert not roster.stuck(209.9)
    assert roster.stuck(210.1)
    roster.sync_missed()
    assert not roster.retry_due(204.9)  # at most one sync per connect timeout
    assert roster.retry_due(205.0)


@pytest.mark.parametrize("timeout_s", [0.0, -1.0, float("nan")])
def test_a_roster_needs_a_positive_timeout(timeout_s: float) -> None:
    with pytest.raises(ValueError, match="connect_timeout_s must be > 0"):
        LearnerRoster(connect_timeout_s=timeout_s)
