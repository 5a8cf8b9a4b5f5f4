"""The robot's state vector (DESIGN.md section 3) and its yaw-invariant split for the model.

:func:`state_vector` builds the one state layout used everywhere (replay buffer, model,
recordings), 37 numbers:

====== ============ ======================================================================
index  name         meaning
====== ============ ======================================================================
0-2    x, y, z      body position relative to the start of the run (m)
3-4    cos, sin yaw heading as a unit vector, so a yaw of +pi and -pi are the same point
5-6    roll, pitch  attitude (rad), small while the robot is upright
7-9    v            linear velocity in the world frame (m/s)
10-12  w            roll, pitch and yaw rates (rad/s)
13-24  q            the 12 joint positions (rad), in ``JOINT_NAMES`` order
25-36  qd           the 12 joint velocities (rad/s)
====== ============ ======================================================================

On a flat floor the dynamics do not depend on where the robot is nor on where it faces.
:func:`split_state` therefore separates the *planar pose* (x, y, yaw) from the 33
*invariant* numbers (z, roll, pitch, the velocity expressed in the heading frame, the
rates, the joints); the model sees only the invariant part and predicts the pose change in
the heading frame, so what it learns in one corner of the arena holds in every other.
"""

from __future__ import annotations

import numpy as np

from rfqd_rt.controller import N_JOINTS

__all__ = [
    "INVARIANT_DIM",
    "STATE_DIM",
    "join_state",
    "split_state",
    "state_vector",
]

STATE_DIM = 13 + 2 * N_JOINTS  # 37
INVARIANT_DIM = STATE_DIM - 4  # 33: drops x, y and the two yaw numbers


def state_vector(
    *,
    position_m: np.ndarray,
    yaw_rad: float,
    roll_rad: float,
    pitch_rad: float,
    linear_velocity_m_s: np.ndarray,
    angular_velocity_rad_s: np.ndarray,
    joint_positions_rad: np.ndarray,
    joint_velocities_rad_s: np.ndarray,
) -> np.ndarray:
    """The 37-number state (see the module docstring for the layout)."""
    return np.concatenate(
        [
            np.asarray(position_m, dtype=np.float64).reshape(3),
            [np.cos(yaw_rad), np.sin(yaw_rad), roll_rad, pitch_rad],
            np.asarray(linear_velocity_m_s, dtype=np.float64).reshape(3),
            np.asarray(angular_velocity_rad_s, dtype=np.float64).reshape(3),
            np.asarray(joint_positions_rad, dtype=np.float64).reshape(N_JOINTS),
            np.asarray(joint_velocities_rad_s, dtype=np.float64).reshape(N_JOINTS),
        ]
    )


def split_state(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States (..., 37) -> planar pose (..., 3: x, y, yaw) and invariant part (..., 33)."""
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1] != STATE_DIM:
        raise ValueError(f"states: last dimension {s.shape[-1]}, must be {STATE_DIM}")
    yaw = np.arctan2(s[..., 4], s[..., 3])
    c, si = np.cos(yaw), np.sin(yaw)
    vx, vy = s[..., 7], s[..., 8]
    heading_velocity = np.stack([c * vx + si * vy, -si * vx + c * vy], axis=-1)
    pose = np.stack([s[..., 0], s[..., 1], yaw], axis=-1)
    invariant = np.concatenate([s[..., 2:3], s[..., 5:7], heading_velocity, s[..., 9:]], axis=-1)
    return pose, invariant


def join_state(pose: np.ndarray, invariant: np.ndarray) -> np.ndarray:
    """Inverse of :func:`split_state`."""
    pose = np.asarray(pose, dtype=np.float64)
    inv = np.asarray(invariant, dtype=np.float64)
    yaw = pose[..., 2]
    c, s = np.cos(yaw), np.sin(yaw)
    hx, hy = inv[..., 3], inv[..., 4]
    world_velocity = np.stack([c * hx - s * hy, s * hx + c * hy], axis=-1)
    return np.concatenate(
        [
            pose[..., 0:2],
            inv[..., 0:1],
            np.stack([c, s], axis=-1),
            inv[..., 1:3],
            world_velocity,
            inv[..., 5:],
        ],
        axis=-1,
    )
