"""drivers.sim_mocap: rate, latency, noise, dropouts and outliers as configured, seeded."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drivers.interface import MocapSource
from drivers.sim_mocap import SimulatedMocap
from rfqd_rt.config import MocapConfig
from rfqd_rt.pose import quaternion_multiply
from scheduler.runtime.clock import TimeOnlyWorld, run_simulated


@dataclasses.dataclass
class StillPose:
    time_s: float
    position_m: tuple[float, float, float] = (0.1, -0.2, 0.1)
    quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


class StillWorld(TimeOnlyWorld):
    """A robot that never moves, on a 1 ms physics step."""

    def __init__(self) -> None:
        super().__init__(step_s=0.001)

    def base_pose(self) -> StillPose:
        return StillPose(self.time_s)


def collect(config: MocapConfig, seconds: float, seed: int = 0):
    world = StillWorld()
    mocap = SimulatedMocap(world, config, np.random.default_rng(seed))

    async def gather():
        frames = []
        async for frame in mocap.frames():
            if frame.receive_time_s > seconds:
                break
            frames.append(frame)
        return frames

    return run_simulated(gather, world), mocap


def test_is_a_mocap_source() -> None:
    assert isinstance(
        SimulatedMocap(StillWorld(), MocapConfig(), np.random.default_rng()), MocapSource
    )


def test_rate_and_latency() -> None:
    config = MocapConfig(rate_hz=100.0, latency_s=0.015, dropout_probability=0.0)
    frames, _ = collect(config, 2.0)
    captures = np.array([f.capture_time_s for f in frames])
    np.testing.assert_allclose(np.diff(captures), 0.01, atol=1e-9)
    delays = np.array([f.receive_time_s - f.capture_time_s for f in frames])
    np.testing.assert_allclose(delays, 0.015, atol=1e-9)
    assert len(frames) == pytest.approx(2.0 * 100 - 1, abs=2)


def test_noise_matches_the_configuration() -> None:
    config = MocapConfig(
        position_noise_m=0.002, orientation_noise_rad=0.01, dropout_probability=0.0,
        outlier_probability=0.0,
    )  # fmt: skip
    frames, _ = collect(config, 50.0)
    errors = np.array([f.position_m for f in frames]) - np.array(StillPose(0.0).position_m)
    assert len(frames) > 4000
    np.testing.assert_allclose(
        errors.mean(axis=0), 0.0, atol=3 * 0.002 / math.sqrt(len(frames)) * 2
    )
    np.testing.assert_allclose(errors.std(axis=0), 0.002, rtol=0.05)
    # Orientation: the angle of the noise rotation follows a Maxwell-like law; its rotation
    # vector components have std sigma. Recover them from q (small angles: v ~ 2 * q_xyz).
    q = np.array([f.quaternion_xyzw for f in frames])
    q *= np.sign(q[:, 3:4])
    np.testing.assert_allclose((2 * q[:, :3]).std(axis=0), 0.01, rtol=0.05)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)


def test_dropouts_and_outliers_occur_at_the_configured_rates() -> None:
    config = MocapConfig(
        dropout_probability=0.1, outlier_probability=0.05, outlier_offset_m=0.2,
        position_noise_m=0.001,
    )  # fmt: skip
    frames, mocap = collect(config, 60.0)
    n = mocap.captured
    assert n > 5900
    # Within 4 binomial standard deviations.
    assert abs(mocap.dropped - 0.1 * n) < 4 * math.sqrt(n * 0.1 * 0.9)
    assert len(frames) == pytest.approx(n - mocap.dropped, abs=2)
    errors = np.linalg.norm(
        np.array([f.position_m for f in frames]) - StillPose(0.0).position_m, axis=1
    )
    far = np.count_nonzero(errors > 0.1)
    assert far == mocap.outliers
    expected = 0.05 * len(frames)
    assert abs(far - expected) < 4 * math.sqrt(len(frames) * 0.05 * 0.95)
    np.testing.assert_allclose(errors[errors > 0.1], 0.2, atol=0.01)


def test_same_seed_same_stream_and_different_seed_different_stream() -> None:
    a, _ = collect(MocapConfig(), 1.0, seed=7)
    b, _ = collect(MocapConfig(), 1.0, seed=7)
    c, _ = collect(MocapConfig(), 1.0, seed=8)
    assert a == b
    assert a != c


def test_orientation_follows_the_body() -> None:
    turned = (0.0, 0.0, math.sin(0.5), math.cos(0.5))  # yaw of 1 rad

    class TurnedWorld(StillWorld):
        def base_pose(self) -> StillPose:
            return StillPose(self.time_s, quaternion_xyzw=turned)

    world = TurnedWorld()
    config = MocapConfig(orientation_noise_rad=0.0, position_noise_m=0.0, outlier_probability=0.0)
    mocap = SimulatedMocap(world, config, np.random.default_rng(0))

    async def first():
        async for frame in mocap.frames():
            return frame

    frame = run_simulated(first, world)
    np.testing.assert_allclose(
        frame.quaternion_xyzw, quaternion_multiply(np.array([0, 0, 0, 1.0]), np.array(turned))
    )
