"""The behaviour selection policy (BSP) of RF-QD: which imagined controller to run next.

Given the robot's pose in the run frame (the start of the run at the origin) and the
imagined candidates' predicted displacements (in the frame of their own start, i.e. their
descriptors), each candidate's predicted end is ``pose.compose(displacement)`` in the run
frame. Its *exploration parameter* is::

    eps(s) = (dist(s, w) - beta) / (max_i dist(s_i, w) - beta)

with ``w`` the nearest unsafe state. The unsafe states are those outside the exploration
disc of radius ``r``, so ``dist(s, w) = r - |s|`` (negative outside) and the largest
distance to them, reached at the centre, is ``r``: ``eps = (r - |s| - beta) / (r - beta)``,
1 at the centre, 0 at ``beta`` inside the edge, negative beyond. A candidate is *safe* when
``eps > 0`` at its predicted end.

Among the safe candidates the BSP prefers (``imagination.priority``):

- ``novelty`` (default): the most novel predicted descriptor w.r.t. the real archive;
- ``safety``: the largest eps (the end closest to the centre);
- ``disagreement``: the largest model disagreement (where the model knows least).

If no candidate is safe it says so, and the caller falls back to recovery.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from rfqd_rt.pose import Pose2D

__all__ = [
    "Priority",
    "SelectionResult",
    "exploration_parameter",
    "predicted_ends",
    "select_behaviour",
]

Priority = Literal["novelty", "safety", "disagreement"]


def predicted_ends(pose: Pose2D, displacements: np.ndarray) -> np.ndarray:
    """Where each displacement (n, 2), applied from ``pose``, ends in the run frame: (n, 2)."""
    d = np.asarray(displacements, dtype=np.float64).reshape(-1, 2)
    c, s = np.cos(pose.yaw_rad), np.sin(pose.yaw_rad)
    return np.stack(
        [pose.x_m + c * d[:, 0] - s * d[:, 1], pose.y_m + s * d[:, 0] + c * d[:, 1]], axis=1
    )


def exploration_parameter(points: np.ndarray, *, radius_m: float, beta_m: float) -> np.ndarray:
    """eps of each point (n, 2) of the run frame (module docstring): 1 at the centre."""
    if not 0.0 <= beta_m < radius_m:
        raise ValueError(f"beta_m = {beta_m!r}: must be in [0, radius_m = {radius_m!r})")
    distance_to_unsafe = radius_m - np.linalg.norm(np.asarray(points, dtype=np.float64), axis=-1)
    return (distance_to_unsafe - beta_m) / (radius_m - beta_m)


@dataclass(frozen=True, slots=True)
class SelectionResult:
    """The chosen candidate (None when none is safe) and every candidate's eps and safety."""

    index: int | None
    exploration: np.ndarray  # (n,) eps at each predicted end
    safe: np.ndarray  # (n,) bool
    ends: np.ndarray  # (n, 2) predicted ends in the run frame

    @property
    def any_safe(self) -> bool:
        return self.index is not None


def select_behaviour(
    pose: Pose2D,
    displacements: np.ndarray,
    *,
    radius_m: float,
    beta_m: float,
    priority: Priority = "novelty",
    novelty: np.ndarray | None = None,
    disagreement: np.ndarray | None = None,
) -> SelectionResult:
    """Pick the best safe candidate by ``priority`` (module docstring); ties go to the first."""
    ends = predicted_ends(pose, displacements)
    eps = exploration_parameter(ends, radius_m=radius_m, beta_m=beta_m)
    safe = eps > 0.0
    if priority == "novelty":
        score = novelty
    elif priority == "disagreement":
        score = disagreement
    elif priority == "safety":
        score = eps
    else:
        raise ValueError(f"priority = {priority!r}: must be novelty, safety or disagreement")
    if score is None:
        raise ValueError(f"priority {priority!r} needs the candidates' {priority}")
    score = np.asarray(score, dtype=np.float64)
    if score.shape != eps.shape:
        raise ValueError(f"{priority}: shape {score.shape}, must be {eps.shape}")
    if not safe.any():
        return SelectionResult(None, eps, safe, ends)
    masked = np.where(safe, score, -np.inf)
    return SelectionResult(int(np.argmax(masked)), eps, safe, ends)
