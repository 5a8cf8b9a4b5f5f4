"""The Qutee's left-right mirror symmetry, as a map on states, actions and transitions.

The robot is symmetric about its body's x-z plane (``drivers.qutee_urdf``: legs at +-45 and
+-135 degrees off the heading, every joint's zero pointing the same way in its leg): the
mirror image of a motion is a motion too, made by the mirrored joint targets. Mirrored
about the run frame's x-z plane (y -> -y):

- leg 1 (front-left) and leg 4 (front-right) trade places, as do legs 2 and 3;
- a shoulder angle changes sign (counter-clockwise becomes clockwise), the elbow and wrist
  keep theirs (their axes are horizontal: "foot down" stays "foot down");
- position (x, -y, z), heading (cos, -sin), roll -roll, pitch unchanged, velocity
  (vx, -vy, vz), rates (-roll rate, pitch rate, -yaw rate).

Both maps are exact and their own inverse. The dynamics model can train on each transition
and its mirror image (``model.mirror_augment``): twice the data for the same executions.
"""

from __future__ import annotations

import numpy as np

from rfqd_rt.controller import JOINTS_PER_LEG, N_JOINTS, N_LEGS
from rfqd_rt.state import STATE_DIM
from rfqd_rt.transitions import ACTION_DIM, Transitions

__all__ = ["mirror_actions", "mirror_joints", "mirror_states", "mirrored"]

# Joint j of the mirror image is joint _SOURCE[j] of the original, times _SIGN[j].
_LEG_SOURCE = (3, 2, 1, 0)  # legs 1, 2, 3, 4 <- 4, 3, 2, 1
_SOURCE = np.array([_LEG_SOURCE[j // JOINTS_PER_LEG] * JOINTS_PER_LEG + j % JOINTS_PER_LEG
                    for j in range(N_JOINTS)])  # fmt: skip
_SIGN = np.tile([-1.0, 1.0, 1.0], N_LEGS)  # shoulder, elbow, wrist

# The 13 body numbers of the state (rfqd_rt.state): x y z cos sin roll pitch vx vy vz
# roll-rate pitch-rate yaw-rate.
_BODY_SIGN = np.array([1, -1, 1, 1, -1, -1, 1, 1, -1, 1, -1, 1, -1], dtype=np.float64)


def mirror_joints(joints: np.ndarray) -> np.ndarray:
    """Joint angles, targets or velocities (..., 12) of the mirror image."""
    q = np.asarray(joints, dtype=np.float64)
    if q.shape[-1] != N_JOINTS:
        raise ValueError(f"joints: last dimension {q.shape[-1]}, must be {N_JOINTS}")
    return q[..., _SOURCE] * _SIGN


def _mirror_joint_blocks(x: np.ndarray) -> np.ndarray:
    """(..., 12 k): each consecutive block of 12 joint numbers mirrored (angles then
    velocities of a state; first-tick then mean targets of an action)."""
    blocks = x.reshape(*x.shape[:-1], -1, N_JOINTS)
    return mirror_joints(blocks).reshape(x.shape)


def mirror_states(states: np.ndarray) -> np.ndarray:
    """States (..., 37) of the mirror image (layout: :mod:`rfqd_rt.state`)."""
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1] != STATE_DIM:
        raise ValueError(f"states: last dimension {s.shape[-1]}, must be {STATE_DIM}")
    return np.concatenate([s[..., :13] * _BODY_SIGN, _mirror_joint_blocks(s[..., 13:])], axis=-1)


def mirror_actions(actions: np.ndarray) -> np.ndarray:
    """Model-step actions (..., 24: the targets at the step's first tick, then their mean
    over the step; :func:`rfqd_rt.controller.step_actions`) of the mirror image."""
    a = np.asarray(actions, dtype=np.float64)
    if a.shape[-1] != ACTION_DIM:
        raise ValueError(f"actions: last dimension {a.shape[-1]}, must be {ACTION_DIM}")
    return _mirror_joint_blocks(a)


def mirrored(transitions: Transitions) -> Transitions:
    """Every transition's mirror image, in the same order."""
    return Transitions(
        mirror_states(transitions.states),
        mirror_actions(transitions.actions),
        mirror_states(transitions.next_states),
    )
