"""Planar poses and the few quaternion facts the algorithm needs.

Quaternions are ``(x, y, z, w)``, the order pybullet and most mocap systems use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Pose2D",
    "body_rates_from_euler_rates",
    "euler_from_quaternion",
    "euler_rates_from_body_rates",
    "quaternion_about_axis",
    "quaternion_from_rotation_vector",
    "quaternion_multiply",
    "rotation_from_euler_zyx",
    "tilt_from_quaternion",
    "wrap_angle",
    "yaw_from_quaternion",
]


def wrap_angle(angle_rad: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (or an array of angles) to [-pi, pi); pi itself maps to -pi."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def yaw_from_quaternion(q_xyzw: np.ndarray | tuple[float, ...]) -> float:
    """Heading of the body x axis projected on the ground plane (rad, ZYX yaw)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def euler_from_quaternion(q_xyzw: np.ndarray | tuple[float, ...]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of the intrinsic Z-Y-X convention (yaw first)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_from_rotation_vector(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation by ``|r|`` rad about ``r``."""
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = np.asarray(r, dtype=float) / angle
    return np.concatenate([axis * math.sin(angle / 2.0), [math.cos(angle / 2.0)]])


def quaternion_about_axis(axis: tuple[float, float, float], angle_rad: float) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation by ``angle_rad`` about ``axis`` (any length;
    a zero axis gives a zero vector part). In plain ``math``: the Foxglove scene calls it 12
    times per joint message, where the numpy version was 4 % of a profiled run's loop."""
    norm = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]) or 1.0
    half = 0.5 * angle_rad
    s = math.sin(half) / norm
    return np.array((axis[0] * s, axis[1] * s, axis[2] * s, math.cos(half)))


def quaternion_multiply(a_xyzw: np.ndarray, b_xyzw: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (rotate by b, then by a)."""
    ax, ay, az, aw = a_xyzw
    bx, by, bz, bw = b_xyzw
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def tilt_from_quaternion(q_xyzw: np.ndarray | tuple[float, ...]) -> float:
    """Angle between the body z axis and the world vertical (rad, 0 = upright)."""
    x, y, _z, _w = (float(v) for v in q_xyzw)
    # z component of the body z axis in the world frame: 1 - 2(x^2 + y^2).
    cos_tilt = 1.0 - 2.0 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, cos_tilt)))


@dataclass(frozen=True, slots=True)
class Pose2D:
    """Position on the floor (m) and heading (rad) of the robot."""

    x_m: float
    y_m: float
    yaw_rad: float

    def relative_to(self, origin: Pose2D) -> Pose2D:
        """This pose expressed in the frame of ``origin`` (origin at 0, heading along +x)."""
        dx, dy = self.x_m - origin.x_m, self.y_m - origin.y_m
        c, s = math.cos(origin.yaw_rad), math.sin(origin.yaw_rad)
        return Pose2D(
            x_m=c * dx + s * dy,
            y_m=-s * dx + c * dy,
            yaw_rad=float(wrap_angle(self.yaw_rad - origin.yaw_rad)),
        )

    def compose(self, local: Pose2D) -> Pose2D:
        """The world pose reached by applying ``local`` (given in this pose's frame)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return Pose2D(
            x_m=self.x_m + c * local.x_m - s * local.y_m,
            y_m=self.y_m + s * local.x_m + c * local.y_m,
            yaw_rad=float(wrap_angle(self.yaw_rad + local.yaw_rad)),
        )

    def distance_from_origin_m(self) -> float:
        """Distance from the world origin (the start of the run) on the floor."""
        return math.hypot(self.x_m, self.y_m)


def rotation_from_euler_zyx(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation Rz(yaw) Ry(pitch) Rx(roll) (the estimator's ZYX attitude)."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=-2,
    )


def body_rates_from_euler_rates(
    roll: np.ndarray, pitch: np.ndarray, rates: np.ndarray
) -> np.ndarray:
    """ZYX Euler rates (..., 3) -> the body frame's angular velocity (..., 3)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    dr, dp, dy = np.moveaxis(rates, -1, 0)
    return np.stack([dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy], axis=-1)


def euler_rates_from_body_rates(
    roll: np.ndarray, pitch: np.ndarray, body: np.ndarray
) -> np.ndarray:
    """Inverse of :func:`body_rates_from_euler_rates` (defined while the pitch is off +-90
    degrees)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    wx, wy, wz = np.moveaxis(body, -1, 0)
    dy = (sr * wy + cr * wz) / cp
    return np.stack([wx + sp * dy, cr * wy - sr * wz, dy], axis=-1)
