"""The recovery policy of RF-QD and the controller-update rule.

Modes, from the robot's distance ``d`` to the centre of the run frame:

- ``explore`` while ``d <= r`` (exploration radius), the BSP picks controllers;
- ``recover`` once ``d > r``: archive controllers walk the robot back, and recovery lasts
  until the robot is past the ``beta`` buffer inside the zone (``d < r - beta``), so it
  does not flicker at the edge;
- ``stop`` once ``d > R`` (recovery radius): stop the robot, stop learning.

In recovery the policy picks the real-archive controller whose current (updated)
displacement, applied from the current pose, ends closest to the centre.

Controller update (after each recovery execution): the executed controller's stored
fitness and descriptor are blended with what was just measured,
``f = (1 - a) f + a f'`` and ``b = (1 - a) b + a b'`` with ``a = recovery.alpha``, and the
entry is re-judged by the archive (it may stay, move or be dropped).
"""

from __future__ import annotations

import enum

import numpy as np

from rfqd_rt.archive import AddResult, UnstructuredArchive
from rfqd_rt.pose import Pose2D
from rfqd_rt.selection import predicted_ends

__all__ = ["Mode", "RecoveryPolicy", "update_controller"]


class Mode(enum.Enum):
    EXPLORE = "explore"
    RECOVER = "recover"
    STOP = "stop"


class RecoveryPolicy:
    """Mode machine with hysteresis, and the homing choice of controller."""

    def __init__(
        self, *, exploration_radius_m: float, recovery_radius_m: float, beta_m: float
    ) -> None:
        if not 0.0 <= beta_m < exploration_radius_m < recovery_radius_m:
            raise ValueError(
                "zones: need 0 <= beta_m < exploration_radius_m < recovery_radius_m, got "
                f"{beta_m!r}, {exploration_radius_m!r}, {recovery_radius_m!r}"
            )
        self.exploration_radius_m = exploration_radius_m
        self.recovery_radius_m = recovery_radius_m
        self.beta_m = beta_m
        self.mode = Mode.EXPLORE

    def update(self, pose: Pose2D) -> Mode:
        """The mode for the robot now at ``pose`` (and remember it)."""
        d = pose.distance_from_origin_m()
        if d > self.recovery_radius_m:
            self.mode = Mode.STOP
        elif self.mode is Mode.EXPLORE and d > self.exploration_radius_m:
            self.mode = Mode.RECOVER
        elif self.mode is not Mode.EXPLORE and d < self.exploration_radius_m - self.beta_m:
            self.mode = Mode.EXPLORE
        elif self.mode is Mode.STOP:
            self.mode = Mode.RECOVER  # back inside the ring, not yet past the buffer
        return self.mode

    def choose(self, pose: Pose2D, archive: UnstructuredArchive) -> int:
        """Position of the elite whose displacement from ``pose`` ends nearest the centre."""
        if len(archive) == 0:
            raise ValueError("recovery needs a non-empty archive")
        ends = predicted_ends(pose, archive.descriptors)
        return int(np.argmin(np.linalg.norm(ends, axis=1)))


def update_controller(
    archive: UnstructuredArchive,
    index: int,
    fitness: float,
    descriptor: np.ndarray,
    *,
    alpha: float,
) -> AddResult:
    """Blend a new measurement into elite ``index`` and re-judge it (module docstring)."""
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha = {alpha!r}: must be in [0, 1]")
    f = (1.0 - alpha) * float(archive.fitnesses[index]) + alpha * float(fitness)
    b = (1.0 - alpha) * archive.descriptors[index] + alpha * np.asarray(
        descriptor, dtype=np.float64
    )
    return archive.update(index, f, b)
