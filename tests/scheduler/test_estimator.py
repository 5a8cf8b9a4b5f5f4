"""scheduler.estimator: the Kalman pose filter through noise, dropouts, outliers and wraps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.interface import MocapFrame
from rfqd_rt.config import EstimatorConfig, MocapConfig
from scheduler.estimator import KalmanPoseEstimator
from tests.helpers import DATA

MOCAP = MocapConfig(position_noise_m=0.002, orientation_noise_rad=0.005)


def frame(
    t: float, x: float, y: float, yaw: float, *, z: float = 0.1, valid: bool = True
) -> MocapFrame:
    return MocapFrame(
        capture_time_s=t,
        receive_time_s=t,
        position_m=(x, y, z),
        quaternion_xyzw=(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
        valid=valid,
    )


def circle(t: float) -> tuple[float, float, float]:
    """A robot walking a circle of 0.3 m at 0.5 rad/s, facing along its path."""
    return 0.3 * math.sin(0.5 * t), 0.3 * (1 - math.cos(0.5 * t)), 0.5 * t


def test_unknown_before_the_first_frame() -> None:
    with pytest.raises(RuntimeError, match="no mocap frame"):
        KalmanPoseEstimator(EstimatorConfig(), MOCAP).estimate()


def test_tracks_a_moving_robot_through_noise() -> None:
    rng = np.random.default_rng(0)
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    errors, speeds, yaw_rates = [], [], []  # speeds: velocity error (m/s)
    for i in range(1000):
        t = i * 0.01
        x, y, yaw = circle(t)
        est.update(frame(t, x + rng.normal(0, 0.002), y + rng.normal(0, 0.002), yaw))
        if t > 1.0:
            s = est.estimate()
            errors.append(math.hypot(s.position_m[0] - x, s.position_m[1] - y))
            true_v = (0.15 * math.cos(0.5 * t), 0.15 * math.sin(0.5 * t))
            speeds.append(
                math.hypot(
                    s.linear_velocity_m_s[0] - true_v[0], s.linear_velocity_m_s[1] - true_v[1]
                )
            )
            yaw_rates.append(s.angular_velocity_rad_s[2])
    # Better than a single frame's noise (2 mm per axis: 2.5 mm on average in the plane).
    assert np.mean(errors) < 0.002
    # The difference of two raw frames would be about 35 cm/s off; the filter does far better.
    assert np.median(speeds) < 0.1
    assert np.mean(yaw_rates) == pytest.approx(0.5, rel=0.05)


def test_yaw_is_unwrapped_across_pi() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    for i in range(800):  # 0.5 rad/s for 8 s: yaw goes past pi
        t = i * 0.01
        est.update(frame(t, 0.0, 0.0, math.remainder(0.5 * t, 2 * math.pi)))
    s = est.estimate()
    assert s.yaw_rad == pytest.approx(0.5 * 7.99, abs=0.01)
    assert s.pose2d().yaw_rad == pytest.approx(math.remainder(0.5 * 7.99, 2 * math.pi), abs=0.01)


def test_outliers_are_rejected_and_counted() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    for i in range(100):
        est.update(frame(i * 0.01, 0.2, 0.1, 0.3))
    verdict = est.update(frame(1.0, 0.3, 0.1, 0.3))  # 10 cm jump
    assert not verdict.accepted
    assert verdict.reason == "outlier"
    assert est.rejected == 1
    assert est.estimate().position_m[0] == pytest.approx(0.2, abs=0.001)


def test_persistent_disagreement_restarts_the_filter() -> None:
    config = EstimatorConfig(max_consecutive_rejections=5)
    est = KalmanPoseEstimator(config, MOCAP)
    for i in range(100):
        est.update(frame(i * 0.01, 0.0, 0.0, 0.0))
    verdicts = [est.update(frame(1.0 + i * 0.01, 0.5, 0.0, 0.0)) for i in range(8)]
    assert [v.reason for v in verdicts[:5]] == ["outlier"] * 4 + ["reinit"]
    assert est.estimate().position_m[0] == pytest.approx(0.5, abs=0.001)


def test_predicts_through_dropped_frames() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    for i in range(200):  # moving at 0.2 m/s along x
        est.update(frame(i * 0.01, 0.2 * i * 0.01, 0.0, 0.0))
    predicted = est.estimate(1.99 + 0.3)  # 300 ms without frames
    assert predicted.position_m[0] == pytest.approx(0.2 * 2.29, abs=0.005)
    assert est.update(frame(2.29, 0.2 * 2.29, 0.0, 0.0)).reason == "update"


def test_long_gap_restarts_at_the_next_frame() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(reinit_after_s=0.5), MOCAP)
    for i in range(50):
        est.update(frame(i * 0.01, 0.0, 0.0, 0.0))
    verdict = est.update(frame(2.0, 0.4, 0.0, 1.0))
    assert verdict.reason == "reinit"
    assert est.estimate().position_m[0] == pytest.approx(0.4)
    assert est.reinitialised == 1


def test_invalid_and_out_of_order_frames_are_ignored() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    assert est.update(frame(0.0, 0.0, 0.0, 0.0, valid=False)).reason == "invalid"
    assert not est.initialised
    est.update(frame(1.0, 0.0, 0.0, 0.0))
    assert est.update(frame(0.5, 0.0, 0.0, 0.0)).reason == "stale"
    assert est.update(frame(1.01, math.nan, 0.0, 0.0)).reason == "invalid"


def test_tilt_of_the_estimate() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    roll = 0.4
    est.update(
        MocapFrame(0.0, 0.0, (0.0, 0.0, 0.1), (math.sin(roll / 2), 0.0, 0.0, math.cos(roll / 2)))
    )
    assert est.estimate().tilt_rad == pytest.approx(roll)


def tilt_of(frame_: MocapFrame) -> float:
    x, y, _, _ = frame_.quaternion_xyzw
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def test_the_false_fall_fixture_gives_no_stop_and_an_honest_tilt() -> None:
    """Issue 14's recording: a fast wobble the filter once rejected for ten frames, coasting
    to a 1.0 rad "fall" the frames never showed (their tilt stays below 0.5 rad)."""
    import json

    from rfqd_rt.config import ExperimentConfig
    from scheduler.watchdog import SafetyAction, Watchdog

    config = ExperimentConfig()
    path = DATA / "false-fall-mocap.jsonl"
    frames = [
        MocapFrame(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(line).items()}
        )
        for line in path.read_text().splitlines()
    ]
    est = KalmanPoseEstimator(config.estimator, config.mocap)
    watchdog = Watchdog(
        exploration_radius_m=50.0, recovery_radius_m=100.0,
        fall_tilt_rad=config.robot.fall_tilt_rad, mocap_stale_s=config.watchdog.mocap_stale_s,
        preempt_on_exploration_exit=True, max_coast_s=config.watchdog.max_coast_s,
        # the first tier's horizon as tuned to catch the flipping controller of test_runtime
        tip_tiers=[(config.watchdog.tip_tiers[0][0], 0.25), *config.watchdog.tip_tiers[1:]],
    )  # fmt: skip
    worst = 0.0
    for f in frames:
        verdict = est.update(f)
        estimate = est.estimate()
        worst = max(worst, abs(estimate.tilt_rad - tilt_of(f)))
        judged = watchdog.judge_state(
            distance_from_centre_m=0.1, tilt_rad=estimate.tilt_rad, exploring=True,
            jump_m=verdict.jump_m, coasting_s=estimate.coasting_s,
            tilt_rate_rad_s=estimate.tilt_rate_rad_s,
        )  # fmt: skip
        # No stop, and no preemption for tipping either: a wobble is not a fall coming.
        assert judged.action is SafetyAction.NONE, (f.capture_time_s, judged.detail)
    assert worst <= 0.1
    assert max(tilt_of(f) for f in frames) < 0.5


def test_a_fast_consistent_rotation_is_followed_not_rejected() -> None:
    # The body rocks in pitch at 6 Hz by 0.35 rad: up to 500 rad/s^2, far beyond the
    # constant-velocity model's process noise, and every frame is genuine.
    rng = np.random.default_rng(2)
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    worst, reasons = 0.0, set()
    for i in range(300):
        t = i * 0.01
        pitch = 0.35 * math.sin(2 * math.pi * 6 * t)
        q = (0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2))
        f = MocapFrame(t, t, (0.1 + rng.normal(0, 0.002), 0.0, 0.1 + 0.02 * abs(math.sin(pitch))),
                       q)  # fmt: skip
        reasons.add(est.update(f).reason)
        worst = max(worst, abs(est.estimate().tilt_rad - abs(pitch)))
    assert "outlier" not in reasons
    assert worst < 0.05
    assert est.estimate().coasting_s == 0.0


def test_an_outlier_during_a_fast_rotation_is_still_rejected() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    for i in range(100):
        t = i * 0.01
        pitch = 0.3 * math.sin(2 * math.pi * 5 * t)
        est.update(MocapFrame(t, t, (0.0, 0.0, 0.1), (0.0, math.sin(pitch / 2), 0.0,
                                                        math.cos(pitch / 2))))  # fmt: skip
    # A marker swap: 12 cm away in 10 ms (12 m/s), no body does that.
    verdict = est.update(MocapFrame(1.0, 1.0, (0.12, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0)))
    assert verdict.reason == "outlier"
    assert est.estimate().coasting_s == pytest.approx(0.01)


def test_a_teleport_that_stays_restarts_with_its_jump_and_a_clock_reset_restarts() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(max_consecutive_rejections=5), MOCAP)
    for i in range(100):
        est.update(frame(i * 0.01, 0.0, 0.0, 0.0))
    verdicts = [est.update(frame(1.0 + i * 0.01, 1.0, 0.0, 0.0)) for i in range(6)]
    assert [v.reason for v in verdicts[:5]] == ["outlier"] * 4 + ["reinit"]
    assert verdicts[4].jump_m == pytest.approx(1.0, abs=0.01)
    assert est.jumps == 1
    # The source clock restarts: frames 100 s "older" are a new time base, not stale ones.
    verdict = est.update(frame(0.01, 1.0, 0.0, 0.0))
    assert (verdict.accepted, verdict.reason) == (True, "clock")
    assert est.update(frame(0.02, 1.0, 0.0, 0.0)).accepted


def test_a_repeated_frame_is_not_fresh_but_repeated_values_are() -> None:
    est = KalmanPoseEstimator(EstimatorConfig(), MOCAP)
    for i in range(50):
        est.update(frame(i * 0.01, 0.001 * i, 0.0, 0.0))
    again = frame(0.49, 0.049, 0.0, 0.0)  # the last frame once more, stamp and all
    assert est.update(again).reason == "frozen"
    assert est.fresh_since_s() == pytest.approx(0.49)
    assert est.last_rejection == "frozen"
    # A robot standing still, its tracker smoothing: the same values, new stamps, fresh.
    for i in range(50, 80):
        assert est.update(frame(i * 0.01, 0.049, 0.0, 0.0)).accepted
    assert est.fresh_since_s() == pytest.approx(0.79)
