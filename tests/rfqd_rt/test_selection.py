"""rfqd_rt.selection: the behaviour selection policy on hand-made poses and candidates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfqd_rt.pose import Pose2D
from rfqd_rt.selection import exploration_parameter, predicted_ends, select_behaviour

ZONES = {"radius_m": 0.5, "beta_m": 0.3}


def test_exploration_parameter_is_one_at_the_centre_zero_at_the_buffer_negative_outside() -> None:
    eps = exploration_parameter(
        np.array([[0.0, 0.0], [0.2, 0.0], [0.0, -0.35], [0.6, 0.0]]), **ZONES
    )
    np.testing.assert_allclose(eps, [1.0, 0.0, -0.75, -2.0], atol=1e-12)


def test_predicted_ends_apply_the_displacement_in_the_robots_frame() -> None:
    pose = Pose2D(0.1, 0.0, math.pi / 2)  # facing +y
    ends = predicted_ends(pose, np.array([[0.2, 0.0], [0.0, 0.1]]))
    np.testing.assert_allclose(ends, [[0.1, 0.2], [0.0, 0.0]], atol=1e-12)


CANDIDATES = np.array(
    [
        [0.30, 0.00],  # forward 30 cm: from the centre ends at 0.3 m, unsafe
        [0.10, 0.00],  # forward 10 cm: safe
        [0.00, -0.15],  # right 15 cm: safe
        [-0.05, 0.0],  # back 5 cm: safest
    ]
)


def test_safe_set_and_novelty_ranking() -> None:
    novelty = np.array([0.9, 0.2, 0.5, 0.1])
    result = select_behaviour(Pose2D(0.0, 0.0, 0.0), CANDIDATES, novelty=novelty, **ZONES)
    assert result.safe.tolist() == [False, True, True, True]
    assert result.index == 2  # the most novel of the safe ones; the most novel overall is unsafe


def test_safety_and_disagreement_priorities() -> None:
    pose = Pose2D(0.0, 0.0, 0.0)
    assert select_behaviour(pose, CANDIDATES, priority="safety", **ZONES).index == 3
    disagreement = np.array([5.0, 0.1, 0.3, 0.2])
    result = select_behaviour(
        pose, CANDIDATES, priority="disagreement", disagreement=disagreement, **ZONES
    )
    assert result.index == 2  # 5.0 belongs to an unsafe candidate


def test_the_robots_pose_decides_what_is_safe() -> None:
    # Near the buffer, facing the centre: only walking forward (back to the centre) is safe.
    pose = Pose2D(0.18, 0.0, math.pi)
    novelty = np.ones(4)
    result = select_behaviour(pose, CANDIDATES, novelty=novelty, **ZONES)
    assert result.safe.tolist() == [True, True, False, False]
    assert result.index == 0


def test_no_safe_candidate_is_reported() -> None:
    pose = Pose2D(0.45, 0.0, 0.0)  # facing outwards at the edge
    result = select_behaviour(pose, CANDIDATES[:2], novelty=np.ones(2), **ZONES)
    assert result.index is None
    assert not result.any_safe
    assert np.all(result.exploration <= 0)


def test_missing_or_misshaped_scores_are_errors() -> None:
    with pytest.raises(ValueError, match="needs the candidates' novelty"):
        select_behaviour(Pose2D(0, 0, 0), CANDIDATES, **ZONES)
    with pytest.raises(ValueError, match=r"shape \(3,\), must be \(4,\)"):
        select_behaviour(Pose2D(0, 0, 0), CANDIDATES, novelty=np.ones(3), **ZONES)
    with pytest.raises(ValueError, match="priority"):
        select_behaviour(Pose2D(0, 0, 0), CANDIDATES, priority="fitness", **ZONES)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="beta_m"):
        exploration_parameter(np.zeros((1, 2)), radius_m=0.5, beta_m=0.5)
