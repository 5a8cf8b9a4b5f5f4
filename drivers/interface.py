"""What every robot and every motion-capture source offers the runtime.

The simulated Qutee implements these today and the Dynamixel/mocap drivers implement the
same protocols, so the runtime never knows which world it drives. All methods are
coroutines: hardware I/O takes time, and the simulation advances only as the event loop's
(simulated) clock does. Time stamps are the event loop's clock, ``loop.time()``, in seconds.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from drivers.errors import DriverError  # defined apart so the CLI imports no driver

__all__ = ["DriverError", "JointState", "MocapFrame", "MocapSource", "RobotDriver"]


@dataclass(frozen=True, slots=True)
class JointState:
    """The 12 joints, in :data:`rfqd_rt.controller.JOINT_NAMES` order."""

    stamp_s: float
    positions_rad: np.ndarray
    velocities_rad_s: np.ndarray


@dataclass(frozen=True, slots=True)
class MocapFrame:
    """One rigid-body pose from motion capture.

    ``capture_time_s`` is when the cameras saw the robot (source clock, mapped to the loop
    clock), ``receive_time_s`` when the host got the frame. A frame with ``valid=False``
    (marker occlusion, untracked body) carries no usable pose.
    """

    capture_time_s: float
    receive_time_s: float
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    valid: bool = True


@runtime_checkable
class RobotDriver(Protocol):
    """A 12-servo position-controlled quadruped."""

    joint_limits_rad: tuple[float, ...]

    async def set_torque(self, enabled: bool) -> None:
        """Enable (stiff, tracking targets) or disable (limp) every servo."""

    async def send_joint_targets(self, targets_rad: np.ndarray) -> None:
        """Command the 12 joint angles; values beyond the limits are clamped."""

    async def read_joint_state(self) -> JointState:
        """Measured joint positions and velocities."""

    async def stand(self) -> None:
        """Go to the neutral pose (every joint at 0) and wait until it is reached."""


@runtime_checkable
class MocapSource(Protocol):
    """A stream of poses of the robot's rigid body."""

    malformed: int  # payloads that were not a frame, dropped (reported on /status)

    def frames(self) -> AsyncIterator[MocapFrame]:
        """Frames in delivery order, for as long as the caller iterates."""
