"""The recovery policy of RF-QD and the controller-update rule.

Modes, from the robot's distance ``d`` to the centre of the run frame:

- ``explore`` while ``d <= r`` (exploration radius), the BSP picks controllers;
- ``recover`` once ``d > r``: archive controllers walk the robot back, and recovery lasts
  until the robot is past the ``beta`` buffer inside the zone (``d < r - beta``), so it
  does not flicker at the edge;
- ``stop`` once ``d > R`` (recovery radius): stop the robot, stop learning.

In recovery the policy picks the real-archive controller whose current (updated)
displacement, applied from the current pose, best brings the robot back: each elite's
displacement *and heading change* (its archive payload) predict where it ends and where
it faces, and the choice looks two controllers ahead, because with a small archive no
single controller may walk towards the centre from where the robot faces, while one that
turns followed by one that walks does. In order of preference:

1. the controller that ends within ``r - beta`` of the centre (back to exploring), nearest;
2. else the first of a pair that ends within ``r - beta``, nearest after the pair;
3. else the controller whose best one- or two-step end is nearest the centre.

With a single-step choice available it is the greedy homing controller of the paper. The
choice also says whether it makes progress at all (ends nearer the centre than the robot is
now): when it does not, repeating it would only walk the robot out, and the caller
(:mod:`rfqd_rt.algorithm`) tries something else: without a model, the *image* of an elite
that does (:meth:`RecoveryPolicy.choose_image`: its mirror image or a quarter turn of it,
:mod:`rfqd_rt.symmetry`, which walks as the image of the elite's walk), else a new
controller.

Elites the caller says not to run now (``excluded``: with a model, those it predicts would
tip the robot from its state) are not picked as the first step; they may still be a pair's
second, which is judged again from the state it starts in. The elites worth asking the
model about are :meth:`RecoveryPolicy.first_steps`: the only ones the choice can pick.

Controller update (after each recovery execution): the executed controller's stored
fitness, descriptor and heading change are blended with what was just measured,
``f = (1 - a) f + a f'`` and ``b = (1 - a) b + a b'`` (the heading along the shorter way
round) with ``a = recovery.alpha``, and the entry is re-judged by the archive (it may stay,
move or be dropped).
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

import numpy as np

from rfqd_rt.archive import AddResult, UnstructuredArchive
from rfqd_rt.pose import Pose2D, wrap_angle
from rfqd_rt.symmetry import GAIT_IMAGES, GaitImage, image_outcomes

__all__ = [
    "MAX_FIRST_STEPS",
    "ImageChoice",
    "Mode",
    "RecoveryChoice",
    "RecoveryPolicy",
    "passed_over",
    "update_controller",
    "with_passed_over",
]


@dataclass(frozen=True, slots=True)
class RecoveryChoice:
    """The elite to execute, and the nearest distance to the centre its plan reaches."""

    index: int
    best_distance_m: float  # after one or two controllers, whichever is nearer
    current_distance_m: float

    @property
    def makes_progress(self) -> bool:
        return self.best_distance_m < self.current_distance_m


@dataclass(frozen=True, slots=True)
class ImageChoice:
    """An image of an elite to execute (:mod:`rfqd_rt.symmetry`), and where it should end."""

    index: int  # the elite it is an image of
    image: GaitImage
    descriptor_m: np.ndarray  # (2,) its predicted end, in its start frame (m)
    heading_change_rad: float  # its predicted heading change (rad)
    best_distance_m: float  # from the centre, where it should end
    current_distance_m: float

    @property
    def makes_progress(self) -> bool:
        return self.best_distance_m < self.current_distance_m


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

    def first_steps(self, pose: Pose2D, archive: UnstructuredArchive) -> np.ndarray:
        """(m,) positions in ``archive`` of the elites :meth:`choose` may pick from ``pose``
        (the ones whose own end is nearest the centre, at most 256): what is worth asking
        the model about before choosing."""
        return _nearest_first(np.hypot(*_ends(pose, archive.descriptors)))

    def choose(
        self, pose: Pose2D, archive: UnstructuredArchive, *, excluded: np.ndarray | None = None
    ) -> RecoveryChoice | None:
        """The elite to execute next (module docstring).

        Args:
            pose: the robot's pose in the run frame.
            archive: the real archive, with at least one elite.
            excluded: (n,) bool, elites not to execute now (the model predicts they would
                tip the robot from its state); they may still be a pair's second step,
                which is judged again from the state it starts in.

        Returns:
            The choice, or None when every elite is excluded.

        Raises:
            ValueError: the archive is empty, or ``excluded`` is not of its length.
        """
        n = len(archive)
        if n == 0:
            raise ValueError("recovery needs a non-empty archive")
        if excluded is not None and np.shape(excluded) != (n,):
            raise ValueError(f"excluded has shape {np.shape(excluded)}: need ({n},)")
        d = archive.descriptors
        turn = archive.extras[:, 0] if archive.extra_dim else np.zeros(n)
        x1, y1 = _ends(pose, d)
        dist1 = np.hypot(x1, y1)
        if excluded is not None:
            if np.all(excluded):
                return None
            dist1 = np.where(excluded, np.inf, dist1)
        target = self.exploration_radius_m - self.beta_m
        here = pose.distance_from_origin_m()
        if np.any(dist1 < target):
            i = int(np.argmin(dist1))
            return RecoveryChoice(i, float(dist1[i]), here)
        # Two steps, from the most promising first steps (bounds the n^2 work).
        first = _nearest_first(dist1)
        yaw1 = pose.yaw_rad + turn[first]
        c1, s1 = np.cos(yaw1)[:, None], np.sin(yaw1)[:, None]
        x2 = x1[first, None] + c1 * d[None, :, 0] - s1 * d[None, :, 1]
        y2 = y1[first, None] + s1 * d[None, :, 0] + c1 * d[None, :, 1]
        best2 = np.hypot(x2, y2).min(axis=1)
        overall = np.minimum(dist1[first], best2)
        if np.any(best2 < target):
            k = int(np.argmin(np.where(best2 < target, best2, np.inf)))
        else:
            k = int(np.argmin(overall))
        return RecoveryChoice(int(first[k]), float(overall[k]), here)

    def choose_image(self, pose: Pose2D, archive: UnstructuredArchive) -> ImageChoice | None:
        """The image of an elite, other than the elite itself, whose predicted end is
        nearest the centre (one step: its 7 images give every elite a walk in 4 directions
        or more); None for an empty archive."""
        n = len(archive)
        if n == 0:
            return None
        turn = archive.extras[:, 0] if archive.extra_dim else np.zeros(n)
        best: ImageChoice | None = None
        here = pose.distance_from_origin_m()
        for image in GAIT_IMAGES[1:]:
            ends_m, turns = image_outcomes(archive.descriptors, turn, image)
            distances = np.hypot(*_ends(pose, ends_m))
            i = int(np.argmin(distances))
            if best is None or distances[i] < best.best_distance_m:
                best = ImageChoice(i, image, ends_m[i].copy(), float(turns[i]),
                                   float(distances[i]), here)  # fmt: skip
        return best


# First steps considered for the two-step lookahead: 256 x n pairs is a few ms at n = 5000.
MAX_FIRST_STEPS = 256


def _nearest_first(distances_m: np.ndarray) -> np.ndarray:
    """Positions of the (n,) ``distances_m`` nearest first, the excluded (inf) left out, at
    most :data:`MAX_FIRST_STEPS`: the first steps the choice considers."""
    allowed = int(np.isfinite(distances_m).sum())
    return np.argsort(distances_m, kind="stable")[: min(allowed, MAX_FIRST_STEPS)]


def _ends(pose: Pose2D, descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each elite's displacement ``descriptors`` (n, 2), applied from ``pose``, ends:
    x (n,) and y (n,) in the run frame (m)."""
    c, s = np.cos(pose.yaw_rad), np.sin(pose.yaw_rad)
    d = descriptors
    return pose.x_m + c * d[:, 0] - s * d[:, 1], pose.y_m + s * d[:, 0] + c * d[:, 1]


def with_passed_over(reason: str, passed_over: int) -> str:
    """``reason`` of a recovery plan that passed over ``passed_over`` elites the model
    predicted would tip the robot (unchanged for none): what ``/episode`` records."""
    return f"{reason} (passed over {passed_over} predicted to tip)" if passed_over else reason


_PASSED_OVER = re.compile(r" \(passed over (\d+) predicted to tip\)$")


def passed_over(reason: str) -> int:
    """How many elites the plan of ``reason`` passed over (:func:`with_passed_over`)."""
    match = _PASSED_OVER.search(reason)
    return int(match.group(1)) if match else 0


def update_controller(
    archive: UnstructuredArchive,
    index: int,
    fitness: float,
    descriptor: np.ndarray,
    heading_change_rad: float | None = None,
    *,
    alpha: float,
) -> AddResult:
    """Blend a new measurement into elite ``index`` and re-judge it (module docstring).

    ``heading_change_rad`` updates the first extra (the heading change) when given.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha = {alpha!r}: must be in [0, 1]")
    f = (1.0 - alpha) * float(archive.fitnesses[index]) + alpha * float(fitness)
    measured = np.asarray(descriptor, dtype=np.float64)
    b = (1.0 - alpha) * archive.descriptors[index] + alpha * measured
    extra = None
    if heading_change_rad is not None and archive.extra_dim:
        extra = archive.extras[index].copy()
        extra[0] = float(wrap_angle(extra[0] + alpha * wrap_angle(heading_change_rad - extra[0])))
    return archive.update(index, f, b, extra)
