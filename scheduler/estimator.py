"""Kalman filter of the robot's body pose from motion-capture frames.

:class:`KalmanPoseEstimator` is synchronous and owns no task; the runtime feeds it frames
and asks it for the state at any time. The filter (filterpy's ``KalmanFilter``) has a
constant-velocity model over six coordinates, position (x, y, z) and attitude (roll,
pitch, yaw), so twelve states: the six coordinates then their six rates. Attitude angles
are kept *unwrapped*: each measured angle is brought within pi of the prediction before
the update, so a robot turning past +-pi does not see a jump of 2 pi.

Robustness:

- **dropped frames**: the filter simply predicts over the longer interval;
- **outliers**: a frame whose innovation has a squared Mahalanobis distance above
  ``gate_chi2`` (chi-square with 6 degrees of freedom) is rejected and counted; after
  ``max_consecutive_rejections`` in a row the measurements win (the robot really moved,
  e.g. it was picked up) and the filter restarts from the next frame;
- **long gaps**: with no accepted frame for ``reinit_after_s`` the filter restarts from the
  next frame rather than trusting a prediction extrapolated over the gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from drivers.interface import MocapFrame
from rfqd_rt.config import EstimatorConfig, MocapConfig
from rfqd_rt.pose import Pose2D, euler_from_quaternion, wrap_angle

__all__ = ["FrameVerdict", "KalmanPoseEstimator", "PoseEstimate"]

_N = 6  # filtered coordinates: x, y, z, roll, pitch, yaw


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """Filtered body state at ``time_s``; attitude angles unwrapped (rad)."""

    time_s: float
    position_m: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]  # roll, pitch, yaw (ZYX), yaw unwrapped
    linear_velocity_m_s: tuple[float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]  # roll, pitch and yaw rates
    position_std_m: float
    last_frame_s: float

    @property
    def yaw_rad(self) -> float:
        return self.attitude_rad[2]

    def pose2d(self) -> Pose2D:
        """Floor position and wrapped heading."""
        return Pose2D(self.position_m[0], self.position_m[1], float(wrap_angle(self.yaw_rad)))

    @property
    def tilt_rad(self) -> float:
        """Angle between the body z axis and the vertical."""
        roll, pitch, _ = self.attitude_rad
        return math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))


@dataclass(frozen=True, slots=True)
class FrameVerdict:
    accepted: bool
    reason: str  # "init", "update", "outlier", "invalid", "stale", "reinit"


def _attitude(quaternion_xyzw: tuple[float, float, float, float]) -> np.ndarray:
    return np.array(euler_from_quaternion(quaternion_xyzw))


class KalmanPoseEstimator:
    """Constant-velocity Kalman filter over position and attitude from mocap frames."""

    def __init__(self, estimator: EstimatorConfig, mocap: MocapConfig) -> None:
        self.config = estimator
        self._position_var = max(mocap.position_noise_m, 1e-4) ** 2
        self._attitude_var = max(mocap.orientation_noise_rad, 1e-3) ** 2
        self._kf: KalmanFilter | None = None
        self._time_s = 0.0
        self._last_accepted_s = -math.inf
        self._rejections_in_row = 0
        # Frames mostly arrive at a few fixed intervals: cache (F, Q) per interval.
        self._transitions: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.accepted = 0
        self.rejected = 0
        self.invalid = 0
        self.reinitialised = 0

    @property
    def initialised(self) -> bool:
        return self._kf is not None

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        cache_key = round(dt * 1e9)  # nanoseconds
        cached = self._transitions.get(cache_key)
        if cached is None:
            cached = self._build_transition(dt)
            if len(self._transitions) < 64:
                self._transitions[cache_key] = cached
        return cached

    def _build_transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F = np.eye(2 * _N)
        F[:_N, _N:] = np.eye(_N) * dt
        q_pos = Q_discrete_white_noise(
            dim=2, dt=dt, var=self.config.acceleration_noise_m_s2**2, block_size=3,
            order_by_dim=False,
        )  # fmt: skip
        q_att = Q_discrete_white_noise(
            dim=2, dt=dt, var=self.config.angular_acceleration_noise_rad_s2**2, block_size=3,
            order_by_dim=False,
        )  # fmt: skip
        Q = np.zeros((2 * _N, 2 * _N))
        # Each block is ordered [3 coordinates, 3 rates]; scatter them into [6 coords, 6 rates].
        pos = [0, 1, 2, 6, 7, 8]
        att = [3, 4, 5, 9, 10, 11]
        Q[np.ix_(pos, pos)] = q_pos
        Q[np.ix_(att, att)] = q_att
        return F, Q

    def _start(self, z: np.ndarray, t_s: float) -> None:
        kf = KalmanFilter(dim_x=2 * _N, dim_z=_N)
        kf.x = np.concatenate([z, np.zeros(_N)])
        kf.H = np.hstack([np.eye(_N), np.zeros((_N, _N))])
        kf.R = np.diag([self._position_var] * 3 + [self._attitude_var] * 3)
        kf.P = np.diag(
            [self._position_var] * 3
            + [self._attitude_var] * 3
            + [self.config.initial_velocity_std_m_s**2] * 3
            + [self.config.initial_angular_velocity_std_rad_s**2] * 3
        )
        self._kf = kf
        self._time_s = t_s
        self._last_accepted_s = t_s
        self._rejections_in_row = 0

    def update(self, frame: MocapFrame) -> FrameVerdict:
        """Fuse one frame (frames must come in capture-time order)."""
        if not frame.valid:
            self.invalid += 1
            return FrameVerdict(False, "invalid")
        t = frame.capture_time_s
        z = np.concatenate([np.asarray(frame.position_m, float), _attitude(frame.quaternion_xyzw)])
        if not np.all(np.isfinite(z)):
            self.invalid += 1
            return FrameVerdict(False, "invalid")
        if self._kf is None:
            self._start(z, t)
            self.accepted += 1
            return FrameVerdict(True, "init")
        if t < self._time_s:
            return FrameVerdict(False, "stale")
        if t - self._last_accepted_s > self.config.reinit_after_s:
            self.reinitialised += 1
            self._start(z, t)
            self.accepted += 1
            return FrameVerdict(True, "reinit")
        kf = self._kf
        if t > self._time_s:
            F, Q = self._transition(t - self._time_s)
            kf.predict(F=F, Q=Q)
            self._time_s = t
        # Bring measured angles within pi of the prediction (unwrapping).
        z[3:] = kf.x[3:_N] + wrap_angle(z[3:] - kf.x[3:_N])
        innovation = z - kf.H @ kf.x
        S = kf.H @ kf.P @ kf.H.T + kf.R
        d2 = float(innovation @ np.linalg.solve(S, innovation))
        if d2 > self.config.gate_chi2:
            self.rejected += 1
            self._rejections_in_row += 1
            if self._rejections_in_row >= self.config.max_consecutive_rejections:
                # Persistent disagreement: trust the measurements, restart from this frame.
                self.reinitialised += 1
                self._start(z, t)
                return FrameVerdict(True, "reinit")
            return FrameVerdict(False, "outlier")
        kf.update(z)
        self._rejections_in_row = 0
        self._last_accepted_s = t
        self.accepted += 1
        return FrameVerdict(True, "update")

    def estimate(self, t_s: float | None = None) -> PoseEstimate:
        """The state predicted to ``t_s`` (default: the last frame's time); filter untouched."""
        if self._kf is None:
            raise RuntimeError("no mocap frame received yet: the pose is unknown")
        kf = self._kf
        x, P = kf.x, kf.P
        t = self._time_s if t_s is None else t_s
        if t > self._time_s:
            F, Q = self._transition(t - self._time_s)
            x, P = kf.get_prediction(F=F, Q=Q)
        x = np.asarray(x).ravel()
        return PoseEstimate(
            time_s=t,
            position_m=(float(x[0]), float(x[1]), float(x[2])),
            attitude_rad=(float(x[3]), float(x[4]), float(x[5])),
            linear_velocity_m_s=(float(x[6]), float(x[7]), float(x[8])),
            angular_velocity_rad_s=(float(x[9]), float(x[10]), float(x[11])),
            position_std_m=float(math.sqrt(max(0.0, np.trace(P[:3, :3]) / 3.0))),
            last_frame_s=self._last_accepted_s,
        )
