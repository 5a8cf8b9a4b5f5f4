"""bench/tip_reaction.py: controllers stopped for tipping, run again from standing."""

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
        watchdog=dataclasses.replace(stand.watchdog, tip_horizon_s=0.0, tip_fast_horizon_s=0.0),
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


@pytest.mark.parametrize(
    ("genotype", "weaker"),
    [
        (LATE_TIPPER, {"tip_horizon_s": 0.25}),  # the horizon before 2026-12-18
        (FAST_TIPPER, {"tip_fast_horizon_s": 0.0}),  # without the fast tier (2026-12-21)
    ],
    ids=["horizon", "fast tier"],
)
def test_the_default_rule_catches_in_time_a_tip_a_weaker_one_catches_too_late(
    genotype: list[float], weaker: dict[str, float]
) -> None:
    tip = bench_module("tip_reaction")
    config = parse_config("", [JUMP])
    saved = tip.replay_one(config, np.array(genotype))
    assert _outcome(saved) == (True, False)
    assert saved.peak_tilt_rad < 0.8
    late = dataclasses.replace(config, watchdog=dataclasses.replace(config.watchdog, **weaker))
    assert _outcome(tip.replay_one(late, np.array(genotype))) == (True, True)  # caught, fell
