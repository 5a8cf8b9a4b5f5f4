"""Kalman filter of the robot's body pose from motion-capture frames.

:class:`KalmanPoseEstimator` is synchronous and owns no task; the runtime feeds it frames
and asks it for the state at any time. The filter (filterpy's ``KalmanFilter``) has a
constant-velocity model over six coordinates, position (x, y, z) and attitude (roll,
pitch, yaw), so twelve states: the six coordinates then their six rates. Attitude angles
are kept *unwrapped*: each measured angle is brought within pi of the prediction before
the update, so a robot turning past +-pi does not see a jump of 2 pi.

Robustness (each a verdict of :meth:`KalmanPoseEstimator.update`, on ``/state`` as ``frame``):

- **dropped frames**: the filter simply predicts over the longer interval;
- **manoeuvres** (``manoeuvre``): a frame whose innovation has a squared Mahalanobis
  distance above ``gate_chi2`` (chi-square, 6 degrees of freedom) but that the body could
  physically have reached from the last accepted frame (within ``max_speed_m_s`` and
  ``max_angular_rate_rad_s``) is a fast motion the constant-velocity model did not foresee:
  the rates' uncertainty is widened and the frame accepted. (Measured on the fixture of
  issue 14: a wobble reversing at 500 rad/s^2 was rejected for ten frames while the
  estimate coasted on its velocity to a 1.0 rad "fall" the frames never showed);
- **outliers** (``outlier``): a frame above the gate that no motion of the body explains
  (a marker swap, a reflection: 10 cm in 10 ms) is rejected and counted; after
  ``max_consecutive_rejections`` in a row the measurements win and the filter restarts
  from the frame (``reinit``); if that moves the body farther than ``jump_m`` the tracking
  jumped (the verdict's ``jump_m``: the pose before and after cannot both be right);
- **long gaps**: with no accepted frame for ``reinit_after_s`` the filter restarts from the
  next frame rather than trusting a prediction extrapolated over the gap (``reinit``);
- **a frozen stream** (``frozen``): the same frame again, capture stamp included (a stuck
  bridge or sender), is not fused and is not fresh: the watchdog's staleness rule sees a
  repeating stream as the silence it is, and says why. (Identical *values* with new stamps
  are not taken as frozen: a tracker that smooths can repeat them for a robot standing
  still, and a false stop is no safer than a missed one);
- **a source clock that jumps**: a capture time more than ``clock_jump_back_s`` before its
  frame's arrival, or after it, is not believed: the arrival time stands in for it
  (counted in ``clock_fixes``); and a frame ``clock_jump_back_s`` older than the last one
  restarts the filter on the new time base (``clock``; a merely late frame is ``stale``).

Freshness (:meth:`KalmanPoseEstimator.fresh_since_s`) is the capture time of the last
accepted frame that was new (capture times being believable, as above).

:attr:`PoseEstimate.coasting_s` is how long the estimate has run on prediction alone
since the last accepted frame: the watchdog holds back on states that coasted too long.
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
    def coasting_s(self) -> float:
        """Time the estimate has run on prediction alone (since the last accepted frame)."""
        return max(0.0, self.time_s - self.last_frame_s)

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

    @property
    def tilt_rate_rad_s(self) -> float:
        """How fast :attr:`tilt_rad` grows (negative: the body rights itself), from the
        filtered roll and pitch rates."""
        roll, pitch, _ = self.attitude_rad
        roll_rate, pitch_rate, _ = self.angular_velocity_rad_s
        c = math.cos(roll) * math.cos(pitch)
        s = math.sqrt(max(0.0, 1.0 - c * c))  # sin(tilt)
        if s < 1e-6:  # upright: any rate tips it
            return math.hypot(roll_rate, pitch_rate)
        dc = (
            -math.sin(roll) * math.cos(pitch) * roll_rate
            - math.cos(roll) * math.sin(pitch) * pitch_rate
        )
        return -dc / s


@dataclass(frozen=True, slots=True)
class FrameVerdict:
    accepted: bool
    reason: str  # init, update, manoeuvre, outlier, invalid, stale, frozen, reinit, clock
    jump_m: float = 0.0  # a restart past estimator.jump_m: how far the pose jumped (m)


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
        self._accepted_z: np.ndarray | None = None  # the last accepted measurement
        self._accepted_t = -math.inf
        self._previous_raw: tuple | None = None  # the last frame as it came: stamp and pose
        # Frames mostly arrive at a few fixed intervals: cache (F, Q) per interval.
        self._transitions: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.accepted = 0
        self.rejected = 0
        self.invalid = 0
        self.reinitialised = 0
        self.manoeuvres = 0
        self.jumps = 0
        self.frozen = 0
        self.clock_resets = 0
        self.last_rejection = ""  # the verdict on the latest frame not accepted
        self.clock_fixes = 0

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
        self._accept(z, t_s)

    def _accept(self, z: np.ndarray, t_s: float) -> None:
        self._last_accepted_s = t_s
        self._rejections_in_row = 0
        self._accepted_z, self._accepted_t = z.copy(), t_s

    def _reachable(self, z: np.ndarray, t_s: float) -> bool:
        """Could the body have got from the last accepted measurement to ``z`` by ``t_s``?"""
        if self._accepted_z is None:
            return False
        c = self.config
        dt = max(t_s - self._accepted_t, 1e-3)
        # Noise margins: a few standard deviations of the measurement itself.
        moved = float(np.linalg.norm(z[:3] - self._accepted_z[:3]))
        turned = float(np.max(np.abs(wrap_angle(z[3:] - self._accepted_z[3:]))))
        return moved <= c.max_speed_m_s * dt + 5.0 * math.sqrt(
            self._position_var
        ) and turned <= c.max_angular_rate_rad_s * dt + 5.0 * math.sqrt(self._attitude_var)

    def fresh_since_s(self) -> float:
        """Capture time of the last accepted frame (what freshness is measured from)."""
        return self._last_accepted_s

    def update(self, frame: MocapFrame) -> FrameVerdict:
        """Fuse one frame (frames must come in capture-time order)."""
        c = self.config
        r = frame.receive_time_s
        same = (frame.capture_time_s, frame.position_m, frame.quaternion_xyzw)
        if self._kf is not None and same == self._previous_raw:
            self.frozen += 1
            self.last_rejection = "frozen"
            return FrameVerdict(False, "frozen")
        self._previous_raw = same
        if not r - c.clock_jump_back_s <= frame.capture_time_s <= r + 1e-9:
            # A capture stamp from another clock: trust the arrival instead.
            self.clock_fixes += 1
            frame = MocapFrame(r, r, frame.position_m, frame.quaternion_xyzw, frame.valid)
        verdict = self._update(frame)
        if not verdict.accepted:
            self.last_rejection = verdict.reason
        return verdict

    def _update(self, frame: MocapFrame) -> FrameVerdict:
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
        if t < self._time_s - self.config.clock_jump_back_s:
            self.clock_resets += 1
            self._start(z, t)
            self.accepted += 1
            return FrameVerdict(True, "clock")
        if t <= self._time_s:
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
        reason = "update"
        if d2 > self.config.gate_chi2:
            if not self._reachable(z, t):
                self.rejected += 1
                self._rejections_in_row += 1
                if self._rejections_in_row >= self.config.max_consecutive_rejections:
                    # Persistent disagreement: trust the measurements, restart from here.
                    assert self._accepted_z is not None
                    jumped = float(np.linalg.norm(z[:3] - self._accepted_z[:3]))
                    self._start(z, t)
                    self.reinitialised += 1
                    if jumped > self.config.jump_m:
                        self.jumps += 1
                        return FrameVerdict(True, "reinit", jump_m=jumped)
                    return FrameVerdict(True, "reinit")
                return FrameVerdict(False, "outlier")
            # A motion the model did not foresee: let the rates follow it.
            c = self.config
            rates = [c.max_speed_m_s**2] * 3 + [c.max_angular_rate_rad_s**2] * 3
            kf.P[_N:, _N:] += np.diag(rates)
            self.manoeuvres += 1
            reason = "manoeuvre"
        kf.update(z)
        self._accept(z, t)
        self.accepted += 1
        return FrameVerdict(True, reason)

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
