"""bench/diagnostics/tip_reaction.py: controllers stopped for tipping, run again from standing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rfqd_rt.config import parse_config
from tests.helpers import FALLER, FAST_TIPPER, FLIPPER, JUMP, LATE_TIPPER, bench_module


def _outcome(trial) -> tuple[bool, bool]:  # type: ignore[no-untyped-def]
    return trial.tipped, trial.fell


def test_a_stopped_tip_a_fall_and_a_walk_are_told_apart() -> None:
    tip = bench_module("tip_reaction")
    stand = tip.with_crouch(parse_config("", [JUMP]), 0.0, -0.785)  # the reaction before the crouch
    assert _outcome(tip.replay_one(stand, np.array(FLIPPER))) == (True, False)  # caught, stood
    fell = tip.replay_one(stand, np.array(FALLER))
    assert _outcome(fell) == (True, True)
    assert fell.peak_tilt_rad > 1.0
    walk = tip.replay_one(stand, np.full(24, 0.5))
    assert _outcome(walk) == (False, False)
    assert walk.peak_tilt_rad < 0.2
    off = dataclasses.replace(
        stand,
        watchdog=dataclasses.replace(stand.watchdog, tip_tiers=()),
    )
    assert _outcome(tip.replay_one(off, np.array(FLIPPER))) == (False, True)  # no rule: it falls
    counted = tip.replay_from_standing(stand, [np.array(FLIPPER), np.array(FALLER)])
    assert (counted.controllers, counted.tipped, counted.falls) == (2, 2, 1)
    assert counted.peak_tilt_rad[2] == fell.peak_tilt_rad
    assert counted.near_falls == 0


def test_the_default_crouch_saves_the_controller_standing_fell_from() -> None:
    tip = bench_module("tip_reaction")
    config = parse_config("", [JUMP])
    assert config.watchdog.tip_crouch_s > 0
    saved = tip.replay_one(config, np.array(FALLER))
    assert _outcome(saved) == (True, False)
    assert saved.peak_tilt_rad < 1.0
    with pytest.raises(ValueError, match="no genotypes"):
        tip.replay_from_standing(config, [])


def _default_and_weaker(genotype: list[float], **weaker: float):  # type: ignore[no-untyped-def]
    """``genotype`` replayed from standing under the default rule, then with ``weaker``
    watchdog keys."""
    tip = bench_module("tip_reaction")
    config = parse_config("", [JUMP])
    default = tip.replay_one(config, np.array(genotype))
    weaker_config = dataclasses.replace(config.watchdog, **weaker)
    return default, tip.replay_one(dataclasses.replace(config, watchdog=weaker_config),
                                   np.array(genotype))  # fmt: skip


def test_the_default_rule_catches_in_time_a_tip_a_weaker_one_catches_too_late() -> None:
    # Without the fast tier (2026-12-21) it is caught by the other one at 0.5 rad: too late.
    saved, late = _default_and_weaker(FAST_TIPPER, tip_tiers=((0.5, 0.4),))
    assert _outcome(saved) == (True, False)
    assert saved.peak_tilt_rad < 0.8
    assert _outcome(late) == (True, True)  # caught, fell


def test_a_crouch_that_starts_at_the_watchdogs_call_saves_what_the_next_tick_lost() -> None:
    """The 0.4 s horizon was chosen (2026-12-18) because at 0.25 s LATE_TIPPER fell (1.10
    rad) when the crouch waited for the next control tick, 8 ms after the call; started at
    the call (the execution wakes on its stop), it peaks at 0.73 rad at 0.25 s."""
    saved, shorter = _default_and_weaker(LATE_TIPPER, tip_tiers=((0.5, 0.25), (0.35, 0.1)))
    assert _outcome(saved) == (True, False)
    assert saved.peak_tilt_rad < 0.6
    assert _outcome(shorter) == (True, False)
    assert shorter.peak_tilt_rad < 0.8
