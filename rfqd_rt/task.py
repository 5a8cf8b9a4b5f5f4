"""The walking task: a controller's descriptor and its arc-following fitness.

The descriptor of an execution is where the robot ended, in the frame of its pose at the
start of that execution. The fitness rewards walking along a circular arc: the arc from the
start to the end that is tangent to the start heading ends with heading ``2*atan2(y, x)``;
the fitness is minus the absolute (wrapped) difference between the measured final heading
and that arc heading, so it lies in [-pi, 0] and 0 means "followed the arc exactly".
"""

from __future__ import annotations

import math

import numpy as np

from rfqd_rt.pose import Pose2D, wrap_angle

__all__ = [
    "FITNESS_MAX",
    "FITNESS_MIN",
    "arc_fitness",
    "arc_fitness_batch",
    "arc_heading_rad",
    "descriptor",
]

FITNESS_MIN = -math.pi
FITNESS_MAX = 0.0


def arc_heading_rad(x_m: float, y_m: float) -> float:
    """Final heading of the arc from the origin, tangent to +x, that ends at (x, y).

    At the origin itself there is no arc; the straight-ahead heading 0 is used, so a robot
    that only turns on the spot scores minus its turn.
    """
    if x_m == 0.0 and y_m == 0.0:
        return 0.0
    return float(wrap_angle(2.0 * math.atan2(y_m, x_m)))


def arc_fitness(x_m: float, y_m: float, yaw_rad: float) -> float:
    """Minus |final heading - arc heading| (wrapped), in [-pi, 0]; inputs in the start frame."""
    for name, v in (("x_m", x_m), ("y_m", y_m), ("yaw_rad", yaw_rad)):
        if not math.isfinite(v):
            raise ValueError(f"arc_fitness: {name} = {v!r}: must be finite")
    error = float(wrap_angle(yaw_rad - arc_heading_rad(x_m, y_m)))
    return -abs(error)


def arc_fitness_batch(x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """:func:`arc_fitness` over arrays of equal shape (same definition at the origin)."""
    x, y, yaw = np.broadcast_arrays(
        np.asarray(x_m, float), np.asarray(y_m, float), np.asarray(yaw_rad, float)
    )
    heading = np.where((x == 0.0) & (y == 0.0), 0.0, 2.0 * np.arctan2(y, x))
    return -np.abs(wrap_angle(yaw - heading))


def descriptor(start: Pose2D, end: Pose2D) -> np.ndarray:
    """Final (x, y) in metres in the frame of the start pose: shape (2,)."""
    local = end.relative_to(start)
    return np.array([local.x_m, local.y_m])
