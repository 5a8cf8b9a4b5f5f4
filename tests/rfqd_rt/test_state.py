"""rfqd_rt.state: the state layout and its yaw-invariant split."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfqd_rt.state import INVARIANT_DIM, STATE_DIM, join_state, split_state, state_vector


def example(yaw: float) -> np.ndarray:
    return state_vector(
        position_m=[0.1, -0.2, 0.1], yaw_rad=yaw, roll_rad=0.01, pitch_rad=-0.02,
        linear_velocity_m_s=[0.05, 0.02, 0.0], angular_velocity_rad_s=[0.0, 0.1, 0.3],
        joint_positions_rad=np.linspace(-0.5, 0.5, 12), joint_velocities_rad_s=np.zeros(12),
    )  # fmt: skip


def test_layout() -> None:
    s = example(0.7)
    assert s.shape == (STATE_DIM,) == (37,)
    assert s[3:5] == pytest.approx([math.cos(0.7), math.sin(0.7)])
    np.testing.assert_allclose(s[13:25], np.linspace(-0.5, 0.5, 12))


def test_yaw_wraparound_is_continuous() -> None:
    np.testing.assert_allclose(example(math.pi - 1e-9), example(-math.pi + 1e-9), atol=1e-8)


def test_split_and_join_are_inverse() -> None:
    states = np.stack([example(y) for y in np.linspace(-3, 3, 7)])
    pose, invariant = split_state(states)
    assert pose.shape == (7, 3)
    assert invariant.shape == (7, INVARIANT_DIM)
    np.testing.assert_allclose(join_state(pose, invariant), states, atol=1e-12)


def test_invariant_part_does_not_depend_on_position_or_heading() -> None:
    s = example(0.3)
    turned = join_state(np.array([1.0, 2.0, -2.0]), split_state(s)[1])
    np.testing.assert_allclose(split_state(turned)[1], split_state(s)[1], atol=1e-12)
    # The velocity was rotated with the heading: its world value changed, its body value did not.
    assert not np.allclose(turned[7:9], s[7:9])


def test_wrong_width_is_refused() -> None:
    with pytest.raises(ValueError, match="must be 37"):
        split_state(np.zeros((2, 36)))
