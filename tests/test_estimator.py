"""scheduler.estimator: the Kalman pose filter through noise, dropouts, outliers and wraps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.interface import MocapFrame
from rfqd_rt.config import EstimatorConfig, MocapConfig
from scheduler.estimator import KalmanPoseEstimator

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
