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
        assert verdict.detail.startswith("left the recovery zone: 0.76 m > 0.75 m")


def test_a_fall_stops_and_comes_first() -> None:
    verdict = dog().judge_state(distance_from_centre_m=0.9, tilt_rad=1.2, exploring=True)
    assert verdict.action is SafetyAction.STOP
    assert verdict.detail.startswith("fall: tilt 1.20 rad")


def test_stale_mocap_stops_past_the_limit() -> None:
    assert dog().judge_freshness(now_s=10.4, last_frame_s=10.0).action is SafetyAction.NONE
    verdict = dog().judge_freshness(now_s=10.6, last_frame_s=10.0)
    assert verdict.action is SafetyAction.STOP
    assert verdict.detail.startswith("mocap stale: no usable frame for 0.60 s")


def test_radii_are_checked() -> None:
    with pytest.raises(ValueError, match="0 < exploration_radius_m < recovery_radius_m"):
        dog(exploration_radius_m=0.8)


@pytest.mark.parametrize(
    ("tilt", "rate", "action"),
    [
        (0.6, 2.0, SafetyAction.PREEMPT),  # 0.6 + 2.0 x 0.25 = 1.1 > 1.0: tipping
        (0.6, 1.0, SafetyAction.NONE),  # reaches 0.85 only: a wobble
        (0.6, -5.0, SafetyAction.NONE),  # righting itself
        (0.4, 20.0, SafetyAction.NONE),  # too upright to call it tipping
        (1.05, -5.0, SafetyAction.STOP),  # past the limit is a fall whatever the rate
    ],
)
def test_a_body_tipping_towards_a_fall_is_preempted_while_exploring(
    tilt: float, rate: float, action: SafetyAction
) -> None:
    w = dog(fall_tilt_rad=1.0, tip_tiers=[(0.5, 0.25)])
    verdict = w.judge_state(
        distance_from_centre_m=0.1, tilt_rad=tilt, exploring=True, tilt_rate_rad_s=rate
    )
    assert verdict.action is action
    recovering = w.judge_state(
        distance_from_centre_m=0.1, tilt_rad=tilt, exploring=False, tilt_rate_rad_s=rate
    )
    # A recovery controller (an elite once executed whole) is left to the fall rule.
    assert recovering.action is (SafetyAction.STOP if action is SafetyAction.STOP
                                 else SafetyAction.NONE)  # fmt: skip


@pytest.mark.parametrize(
    ("tilt", "rate", "action", "horizon_s"),
    [
        (0.45, 6.0, SafetyAction.PREEMPT, 0.1),  # 0.45 + 6 x 0.1 = 1.05: too fast to wait
        (0.45, 5.0, SafetyAction.NONE, None),  # reaches 0.95 in 0.1 s: the slow tier's wait
        (0.39, 50.0, SafetyAction.NONE, None),  # below the fast tier's tilt, however fast
        (0.6, 2.0, SafetyAction.PREEMPT, 0.25),  # the slow tier, as without the fast one
    ],
)
def test_a_tilt_rising_fast_is_tipping_before_the_slow_tiers_tilt(
    tilt: float, rate: float, action: SafetyAction, horizon_s: float | None
) -> None:
    w = dog(fall_tilt_rad=1.0, tip_tiers=[(0.5, 0.25), (0.4, 0.1)])
    verdict = w.judge_state(
        distance_from_centre_m=0.1, tilt_rad=tilt, exploring=True, tilt_rate_rad_s=rate
    )
    assert verdict.action is action
    assert w.tipping_horizon_s(tilt, rate) == horizon_s
    if horizon_s is not None:
        assert verdict.detail.endswith(f"within {horizon_s} s")  # which tier, in words
    # Each tier's horizon 0 turns that tier off, and only that one.
    fast_off = dog(fall_tilt_rad=1.0, tip_tiers=[(0.5, 0.25)])
    assert (fast_off.tipping_horizon_s(tilt, rate) is None) is (horizon_s != 0.25)
    slow_off = dog(fall_tilt_rad=1.0, tip_tiers=[(0.4, 0.1)])
    assert slow_off.tipping_horizon_s(tilt, rate) == (0.1 if horizon_s == 0.1 else None)


def test_the_tilt_rate_is_the_derivative_of_the_tilt() -> None:
    from scheduler.estimator import PoseEstimate

    def estimate(roll: float, pitch: float, roll_rate: float, pitch_rate: float) -> PoseEstimate:
        return PoseEstimate(
            time_s=0.0, position_m=(0.0, 0.0, 0.1), attitude_rad=(roll, pitch, 0.3),
            linear_velocity_m_s=(0.0, 0.0, 0.0),
            angular_velocity_rad_s=(roll_rate, pitch_rate, 1.0), position_std_m=0.0,
            last_frame_s=0.0,
        )  # fmt: skip

    dt = 1e-6
    for roll, pitch, rr, pr in [
        (0.3, 0.2, 1.5, -0.7),
        (-0.5, 0.1, -2.0, 3.0),
        (0.0, 0.4, 0.0, 1.0),
    ]:
        now, later = (
            estimate(roll, pitch, rr, pr),
            estimate(roll + rr * dt, pitch + pr * dt, rr, pr),
        )
        assert now.tilt_rate_rad_s == pytest.approx((later.tilt_rad - now.tilt_rad) / dt, rel=1e-4)
    assert estimate(0.0, 0.0, 3.0, 4.0).tilt_rate_rad_s == pytest.approx(5.0)  # upright
