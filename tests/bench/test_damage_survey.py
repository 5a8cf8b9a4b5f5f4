"""bench/diagnostics/damage_survey.py: every controller once from standing, per damage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfqd_rt.config import parse_config
from tests.helpers import bench_module

survey = bench_module("damage_survey")


def test_summarise_counts_the_untipped_their_reach_and_the_stops() -> None:
    outcomes = [
        survey.Outcome(None, False, (0.3, 0.0)),  # east
        survey.Outcome(None, False, (0.0, 0.2)),  # north
        survey.Outcome(None, False, (0.25, 0.01)),  # east again: the same sector
        survey.Outcome(0.5, False, (0.9, 0.9)),  # stopped: its move is not a reach
        survey.Outcome(1.5, False, (0.0, 0.0)),
        survey.Outcome(None, True, (0.0, -0.4)),  # fell before the rule could stop it
    ]
    s = survey.summarise("limp", outcomes)
    assert (s.controllers, s.untipped, s.tipped, s.falls) == (6, 3, 2, 1)
    assert s.median_stop_s == pytest.approx(1.0)
    assert s.median_distance_m == pytest.approx(0.25, abs=0.001)
    assert s.sectors == 2
    none = survey.summarise("limp", [survey.Outcome(0.2, False, (0.0, 0.0))])
    assert none.untipped == 0
    assert math.isnan(none.median_distance_m)
    assert none.sectors == 0
    with pytest.raises(ValueError, match="no outcomes"):
        survey.summarise("limp", [])


def test_a_gait_walks_intact_and_locked_but_tips_the_robot_limp() -> None:
    config = parse_config("", ["controller.execution_s=2.0"])
    gait = np.random.default_rng(3).uniform(size=(3, 24))[2:]  # a gait that a limp leg 2 tips
    intact, limp, locked = survey.survey(config, gait, leg=2)
    assert (intact.untipped, limp.tipped, locked.untipped) == (1, 1, 1)
    assert 0.5 < limp.median_stop_s < 2.0
    moved = {case: np.array(survey.run_one(config, gait[0], case, 2).displacement_m)
             for case in ("intact", "locked")}  # fmt: skip
    # The locked leg is held: the same gait takes the robot elsewhere.
    assert np.linalg.norm(moved["intact"] - moved["locked"]) > 0.03
    with pytest.raises(ValueError, match="case 'broken': must be one of intact, limp, locked"):
        survey.survey(config, gait, cases=("broken",))
    with pytest.raises(ValueError, match="leg 0: must be 1-4"):
        survey.survey(config, gait, leg=0)


# Controller 8 of seed 1's 2-hour RF-QD repertoire (2026-12-20), rounded: jumped to from
# standing it tips the robot in 0.12 s; one of 27 of 210 that did.
JUMPER = [
    0.962, 0.281, 0.574, 0.466, 0.121, 0.105, 0.962, 0.751, 0.226, 0.959, 0.504, 0.654,
    0.955, 0.759, 0.495, 0.991, 0.125, 0.547, 0.993, 0.55, 0.843, 0.823, 0.474, 0.846,
]  # fmt: skip


def test_a_gait_that_tips_the_robot_when_jumped_to_walks_when_ramped_in() -> None:
    jumped = parse_config("", ["controller.execution_s=1.0"])  # the default: no ramp
    ramped = parse_config("", ["controller.execution_s=1.0", "controller.ramp_s=0.3"])
    first = survey.run_one(jumped, np.array(JUMPER), "intact", 1)
    assert first.tipped_at_s is not None
    assert first.tipped_at_s < 0.3
    after = survey.run_one(ramped, np.array(JUMPER), "intact", 1)
    assert after.tipped_at_s is None
    assert not after.fell
    assert math.hypot(*after.displacement_m) > 0.05  # and it still walks
