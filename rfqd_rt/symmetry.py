"""The Qutee's symmetries (its left-right mirror, its quarter turns), as maps on states,
actions, transitions and gaits.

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

The body is square and its legs stand a quarter turn apart, so a gait also has *images*
(:data:`GAIT_IMAGES`): its mirror image and its turns by a quarter, a half and three
quarters (each leg does what the leg a quarter turn clockwise of it did), and their
mirrors: the 8 symmetries of a square. An image of a gait walks as the image of its walk:
the displacement mirrored (y -> -y) and turned with it, the heading change of the mirror
negated (:func:`image_outcomes`). On the simulated Qutee, 4 random gaits and their 7 images
each, 5 s from standing, land within a median 1.2 cm (at most 2.2 cm) of that prediction,
turning within 0.12 rad (a gait run twice lands within a median 2.1 cm). On the real robot
it is only as good as its symmetry (servo calibration, mass, markers). The gait's joint
targets are the image's exactly (:func:`image_genotypes`; tests/rfqd_rt/test_symmetry.py).

A quarter turn is a map on states and transitions too (:func:`turn_states`,
:func:`image_transitions`): the motion turned about the vertical, its legs renamed so the
heading stays on the leg-1 side. Position and world velocity turn with it, the attitude
``R`` becomes ``Rz(t) R Rz(-t)`` (exactly; while level the roll becomes minus the pitch and
the pitch the roll), the rates follow through the body's angular velocity. The simulated
Qutee runs a gait's image as the image of the gait's states: 2 random gaits, 3 images each,
5 s from standing, positions within 0.4-2.8 cm and roll and pitch within 0.004-0.18 rad
at worst (the larger where a foot's contact parted the two runs; not turned, 0.38-0.52 rad
apart). ``model.turn_augment`` trains the model on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rfqd_rt.controller import (
    GENOTYPE_DIM,
    JOINTS_PER_LEG,
    N_JOINTS,
    N_LEGS,
    sample_count,
    validate_genotypes,
)
from rfqd_rt.pose import (
    body_rates_from_euler_rates,
    euler_rates_from_body_rates,
    rotation_from_euler_zyx,
)
from rfqd_rt.state import STATE_DIM
from rfqd_rt.transitions import ACTION_DIM, Transitions

__all__ = [
    "GAIT_IMAGES",
    "GaitImage",
    "image_genotypes",
    "image_outcomes",
    "image_transitions",
    "images_per_epoch",
    "mirror_actions",
    "mirror_joints",
    "mirror_states",
    "mirrored",
    "training_images",
    "turn_actions",
    "turn_states",
]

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


def turn_states(states: np.ndarray, quarter_turns: int) -> np.ndarray:
    """States (..., 37) of the motion turned counter-clockwise by ``quarter_turns`` quarters
    about the run frame's origin, its legs renamed so that the heading stays the leg-1 side's
    (leg j does what leg j - k did): the same body pose turned, seen from a body frame a
    quarter turn back.

    Position, world velocity and the body's attitude are turned exactly: the rotation ``R``
    becomes ``Rz(t) R Rz(-t)`` (the heading is unchanged while level; tilted, it moves by
    second order), the rates follow through the body frame's angular velocity.
    """
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1] != STATE_DIM:
        raise ValueError(f"states: last dimension {s.shape[-1]}, must be {STATE_DIM}")
    k = quarter_turns % 4
    if k == 0:
        return s.copy()
    c, si = (1, 0, -1, 0)[k], (0, 1, 0, -1)[k]  # exact cosine and sine of k quarters
    turn = np.array([[c, -si, 0], [si, c, 0], [0, 0, 1]], dtype=np.float64)
    yaw = np.arctan2(s[..., 4], s[..., 3])
    roll, pitch = s[..., 5], s[..., 6]
    attitude = turn @ rotation_from_euler_zyx(roll, pitch, yaw) @ turn.T
    roll2 = np.arctan2(attitude[..., 2, 1], attitude[..., 2, 2])
    pitch2 = np.arcsin(np.clip(-attitude[..., 2, 0], -1.0, 1.0))
    yaw2 = np.arctan2(attitude[..., 1, 0], attitude[..., 0, 0])
    body = body_rates_from_euler_rates(roll, pitch, s[..., 10:13]) @ turn.T
    rates = euler_rates_from_body_rates(roll2, pitch2, body)
    out = s.copy()
    out[..., 0:3] = s[..., 0:3] @ turn.T
    out[..., 3], out[..., 4] = np.cos(yaw2), np.sin(yaw2)
    out[..., 5], out[..., 6] = roll2, pitch2
    out[..., 7:10] = s[..., 7:10] @ turn.T
    out[..., 10:13] = rates
    out[..., 13:] = _turn_joint_blocks(s[..., 13:], k)
    return out


def _turn_joint_blocks(x: np.ndarray, quarter_turns: int) -> np.ndarray:
    """(..., 12 k): each block of 12 joint numbers with leg j taking leg j - k's."""
    legs = x.reshape(*x.shape[:-1], -1, N_LEGS, JOINTS_PER_LEG)
    return np.roll(legs, quarter_turns, axis=-2).reshape(x.shape)


def turn_actions(actions: np.ndarray, quarter_turns: int) -> np.ndarray:
    """Model-step actions (..., 24) of the motion turned as :func:`turn_states` turns it."""
    a = np.asarray(actions, dtype=np.float64)
    if a.shape[-1] != ACTION_DIM:
        raise ValueError(f"actions: last dimension {a.shape[-1]}, must be {ACTION_DIM}")
    return _turn_joint_blocks(a, quarter_turns % 4)


@dataclass(frozen=True, slots=True)
class GaitImage:
    """One of the square's 8 symmetries, as a map on gaits: first mirrored (or not), then
    turned counter-clockwise by ``quarter_turns`` quarters."""

    mirrored: bool
    quarter_turns: int  # 0..3

    def __str__(self) -> str:
        turn = ("", "a quarter turn", "a half turn", "three quarter turns")[self.quarter_turns]
        if self.mirrored:
            return "mirrored" + (f", {turn}" if turn else "")
        return turn or "itself"


# The identity first, then the other 7.
GAIT_IMAGES: tuple[GaitImage, ...] = tuple(
    GaitImage(mirrored, k) for mirrored in (False, True) for k in range(4)
)


def training_images(*, mirror: bool, turns: bool) -> tuple[GaitImage, ...]:
    """The images a model trains on, the identity (each transition itself) first:
    ``model.mirror_augment`` adds the mirror, ``model.turn_augment`` the three quarter
    turns (both: all 8)."""
    return tuple(
        image for image in GAIT_IMAGES
        if (mirror or not image.mirrored) and (turns or image.quarter_turns == 0)
    )  # fmt: skip


def images_per_epoch(images: int, limit: int) -> int:
    """How many images' worth of rows an epoch trains on, of the ``images`` trained on:
    ``model.images_per_epoch`` (``limit``; 0: all of them)."""
    return min(images, limit) if limit > 0 else images


def image_transitions(transitions: Transitions, image: GaitImage) -> Transitions:
    """Every transition's ``image`` (mirrored first, then turned), in the same order: the
    transitions the image of each gait would give (:func:`image_genotypes`)."""
    t = mirrored(transitions) if image.mirrored else transitions
    if image.quarter_turns == 0:
        return t
    k = image.quarter_turns
    return Transitions(
        turn_states(t.states, k), turn_actions(t.actions, k), turn_states(t.next_states, k)
    )


def _negated_signals(triples: np.ndarray, samples: int) -> np.ndarray:
    """(..., 3) signal genes whose signal is minus the given one's, sample for sample.

    A square wave +a for its first ``up`` samples and -a after, negated, is +a for
    ``samples - up`` samples starting ``up`` samples in: the duty ``(samples - up) /
    samples`` with the phase moved back by ``up`` samples. Smoothing (a circular
    convolution) commutes with both.
    """
    amplitude, phase, duty = np.moveaxis(triples, -1, 0)
    up = sample_count(duty, samples)  # as the controller counts them
    start = sample_count(phase, samples)
    return np.stack([amplitude, np.mod(start - up, samples) / samples, (samples - up) / samples],
                    axis=-1)  # fmt: skip


def image_genotypes(genotypes: np.ndarray, image: GaitImage, *, samples: int) -> np.ndarray:
    """The gaits (n, 24) whose joint targets are ``image`` of those of ``genotypes``
    (n, 24) (or (24,)), for a controller sampling ``samples`` points per period
    (``controller.samples_per_period``).

    Raises:
        ValueError: a genotype is not 24 numbers in [0, 1].
    """
    g = validate_genotypes(genotypes).reshape(-1, N_LEGS, 2, 3).copy()
    if image.mirrored:
        g = g[:, list(_LEG_SOURCE)]
        g[:, :, 0] = _negated_signals(g[:, :, 0], samples)  # shoulders turn the other way
    # Legs are numbered counter-clockwise: turned by k quarters, leg j does what leg j - k did.
    g = np.roll(g, image.quarter_turns, axis=1)
    return g.reshape(-1, GENOTYPE_DIM)


def image_outcomes(
    descriptors_m: np.ndarray, heading_changes_rad: np.ndarray, image: GaitImage
) -> tuple[np.ndarray, np.ndarray]:
    """Where ``image`` of a gait ends, given where the gait ends: descriptors (n, 2) (the
    end in the start frame, m) and heading changes (n,) (rad) of the image."""
    d = np.asarray(descriptors_m, dtype=np.float64).reshape(-1, 2)
    turn = np.asarray(heading_changes_rad, dtype=np.float64).reshape(-1)
    x, y = d[:, 0], d[:, 1]
    if image.mirrored:
        y, turn = -y, -turn
    angle = image.quarter_turns * math.pi / 2
    c, s = round(math.cos(angle)), round(math.sin(angle))  # exact quarter turns
    return np.stack([c * x - s * y, s * x + c * y], axis=-1), turn
