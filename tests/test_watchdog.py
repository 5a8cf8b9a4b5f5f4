"""scheduler.watchdog: the rules, in order, with their thresholds."""

from __future__ import annotations

import pytest

from scheduler.watchdog import SafetyAction, Watchdog


def dog(**overrides) -> Watchdog:
    settings = dict(
        exploration_radius_m=0.5, recovery_radius_m=0.75, fall_tilt_rad=1.0, mocap_stale_s=0.5,
        preempt_on_exploration_exit=True,
    )  # fmt: skip
    settings.update(overrides)
    return Watchdog(**settings)


def test_inside_the_exploration_zone_is_fine() -> None:
    verdict = dog().judge_state(distance_from_centre_m=0.49, tilt_rad=0.1, exploring=True)
    assert verdict.action is SafetyAction.NONE


def test_leaving_the_exploration_zone_preempts_only_while_exploring() -> None:
    assert (
        dog().judge_state(distance_from_centre_m=0.51, tilt_rad=0.0, exploring=True).action
        is SafetyAction.PREEMPT
    )
    assert (
        dog().judge_state(distance_from_centre_m=0.51, tilt_rad=0.0, exploring=False).action
        is SafetyAction.NONE
    )
    off = dog(preempt_on_exploration_exit=False)
    assert (
        off.judge_state(distance_from_centre_m=0.51, tilt_rad=0.0, exploring=True).action
        is SafetyAction.NONE
    )


def test_leaving_the_recovery_zone_stops_in_any_mode() -> None:
    for exploring in (True, False):
        verdict = dog().judge_state(distance_from_centre_m=0.76, tilt_rad=0.0, exploring=exploring)
        assert verdict.action is SafetyAction.STOP
        assert verdict.cause.startswith("left the recovery zone: 0.76 m > 0.75 m")


def test_a_fall_stops_and_comes_first() -> None:
    verdict = dog().judge_state(distance_from_centre_m=0.9, tilt_rad=1.2, exploring=True)
    assert verdict.action is SafetyAction.STOP
    assert verdict.cause.startswith("fall: tilt 1.20 rad")


def test_stale_mocap_stops_past_the_limit() -> None:
    assert dog().judge_freshness(now_s=10.4, last_frame_s=10.0).action is SafetyAction.NONE
    verdict = dog().judge_freshness(now_s=10.6, last_frame_s=10.0)
    assert verdict.action is SafetyAction.STOP
    assert verdict.cause.startswith("mocap stale: no usable frame for 0.60 s")


def test_radii_are_checked() -> None:
    with pytest.raises(ValueError, match="0 < exploration_radius_m < recovery_radius_m"):
        dog(exploration_radius_m=0.8)
