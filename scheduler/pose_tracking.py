"""Pose tracking: mocap frames through the Kalman estimator onto the bus, in a frame.

:class:`PoseTracker` is the estimator task of a run and of a navigation trial alike: every
frame goes out as ``/mocap``, into the estimator, and (once it is initialised) the estimate
goes out as ``/state`` in a :class:`RunFrame`, set from the first estimate (a run: the
robot's pose when it started is the origin, heading +x) or given (a resumed run's recorded
origin; navigation's world frame, the identity).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass

from drivers.interface import MocapSource
from rfqd_rt import messages as msg
from rfqd_rt.pose import Pose2D, wrap_angle
from scheduler.estimator import KalmanPoseEstimator, PoseEstimate
from scheduler.runtime.bus import Bus
from scheduler.runtime.clock import LoopClock

__all__ = ["PoseTracker", "RunFrame", "RunFrameBody"]


@dataclass(frozen=True, slots=True)
class RunFrameBody:
    """The body's state in a run frame (m, rad, m/s, rad/s)."""

    position_m: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]
    linear_velocity_m_s: tuple[float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]


class RunFrame:
    """The frame of a pose ``origin`` (the robot's at the start of the run; heading +x)."""

    def __init__(self, origin: Pose2D) -> None:
        self.origin = origin
        self._c, self._s = math.cos(self.origin.yaw_rad), math.sin(self.origin.yaw_rad)

    def _rotate(self, x: float, y: float) -> tuple[float, float]:
        return self._c * x + self._s * y, -self._s * x + self._c * y

    def pose(self, estimate: PoseEstimate) -> Pose2D:
        return estimate.pose2d().relative_to(self.origin)

    def body(self, estimate: PoseEstimate) -> RunFrameBody:
        x, y, z = estimate.position_m
        rx, ry = self._rotate(x - self.origin.x_m, y - self.origin.y_m)
        vx, vy, vz = estimate.linear_velocity_m_s
        rvx, rvy = self._rotate(vx, vy)
        roll, pitch, yaw = estimate.attitude_rad
        return RunFrameBody(
            position_m=(rx, ry, z),  # heights stay absolute: the floor is the floor
            attitude_rad=(roll, pitch, float(wrap_angle(yaw - self.origin.yaw_rad))),
            linear_velocity_m_s=(rvx, rvy, vz),
            angular_velocity_rad_s=estimate.angular_velocity_rad_s,
        )


class PoseTracker:
    """The estimator task (module docstring).

    Args:
        estimator: the Kalman filter the frames go into.
        bus: where ``/mocap`` and ``/state`` are published.
        clock: the loop's clock (``published_s``).
        origin: the frame's origin; None: the first estimate's pose.
        distance_m: the ``distance_from_centre_m`` of a pose in the frame (default: from
            the origin; navigation: to the goal).
        on_pose: called with every published pose (navigation keeps the path).
    """

    def __init__(
        self,
        estimator: KalmanPoseEstimator,
        bus: Bus,
        clock: LoopClock,
        *,
        origin: Pose2D | None = None,
        distance_m: Callable[[Pose2D], float] = Pose2D.distance_from_origin_m,
        on_pose: Callable[[Pose2D], None] = lambda pose: None,
    ) -> None:
        self.estimator = estimator
        self.frame: RunFrame | None = None
        self.ready = asyncio.Event()  # set once the frame is: /state flows from then on
        self._bus = bus
        self._clock = clock
        self._origin = origin
        self._distance_m = distance_m
        self._on_pose = on_pose

    async def track(self, mocap: MocapSource) -> None:
        """Run until cancelled or the source ends."""
        async for frame in mocap.frames():
            self._bus.publish(
                msg.MocapMessage(
                    capture_time_s=frame.capture_time_s, receive_time_s=frame.receive_time_s,
                    position_m=frame.position_m, quaternion_xyzw=frame.quaternion_xyzw,
                    valid=frame.valid,
                )
            )  # fmt: skip
            verdict = self.estimator.update(frame)
            if not self.estimator.initialised:
                continue
            estimate = self.estimator.estimate()
            if self.frame is None:
                self.frame = RunFrame(estimate.pose2d() if self._origin is None else self._origin)
                self.ready.set()
            body = self.frame.body(estimate)
            pose = self.frame.pose(estimate)
            self._on_pose(pose)
            self._bus.publish(
                msg.StateMessage(
                    time_s=estimate.time_s, published_s=self._clock.now_s(),
                    pose=msg.pose_message(pose), height_m=body.position_m[2],
                    linear_velocity_m_s=body.linear_velocity_m_s,
                    yaw_rate_rad_s=estimate.angular_velocity_rad_s[2], tilt_rad=estimate.tilt_rad,
                    tilt_rate_rad_s=estimate.tilt_rate_rad_s,
                    distance_from_centre_m=self._distance_m(pose),
                    position_std_m=estimate.position_std_m, frame=verdict.reason,  # type: ignore[arg-type]
                    coasting_s=estimate.coasting_s, jump_m=verdict.jump_m,
                )
            )  # fmt: skip

    def body_now(self) -> RunFrameBody:
        assert self.frame is not None
        return self.frame.body(self.estimator.estimate(self._clock.now_s()))

    def pose_now(self) -> Pose2D:
        assert self.frame is not None
        return self.frame.pose(self.estimator.estimate(self._clock.now_s()))
