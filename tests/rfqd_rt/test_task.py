"""rfqd_rt.task and rfqd_rt.pose: arc fitness, descriptors, frames, quaternions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from rfqd_rt.pose import (
    Pose2D,
    euler_from_quaternion,
    quaternion_from_rotation_vector,
    quaternion_multiply,
    tilt_from_quaternion,
    wrap_angle,
    yaw_from_quaternion,
)
from rfqd_rt.task import arc_fitness, arc_heading_rad, descriptor

PI = math.pi
finite = st.floats(-10.0, 10.0, allow_nan=False)


def test_straight_ahead_is_perfect() -> None:
    assert arc_fitness(0.3, 0.0, 0.0) == 0.0


def test_straight_ahead_but_turned_is_penalised_by_the_turn() -> None:
    assert arc_fitness(0.3, 0.0, 0.4) == pytest.approx(-0.4)
    assert arc_fitness(0.3, 0.0, -0.4) == pytest.approx(-0.4)


def test_quarter_circle_to_the_left() -> None:
    # Radius 0.2 around (0, 0.2): ends at (0.2, 0.2) heading +pi/2.
    assert arc_heading_rad(0.2, 0.2) == pytest.approx(PI / 2)
    assert arc_fitness(0.2, 0.2, PI / 2) == pytest.approx(0.0)
    assert arc_fitness(0.2, 0.2, 0.0) == pytest.approx(-PI / 2)


def test_quarter_circle_to_the_right() -> None:
    assert arc_fitness(0.2, -0.2, -PI / 2) == pytest.approx(0.0)


def test_half_circle_ends_facing_back() -> None:
    assert arc_fitness(0.0, 0.4, PI) == pytest.approx(0.0, abs=1e-12)
    assert arc_fitness(0.0, 0.4, -PI) == pytest.approx(0.0, abs=1e-12)


def test_backwards() -> None:
    # Walking straight back keeps the start heading along the (degenerate) arc.
    assert arc_fitness(-0.3, 0.0, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert arc_fitness(-0.3, 0.0, PI) == pytest.approx(-PI)
    assert arc_fitness(-0.3, -0.0, 0.0) == pytest.approx(0.0, abs=1e-12)


def test_origin_is_defined() -> None:
    assert arc_heading_rad(0.0, 0.0) == 0.0
    assert arc_fitness(0.0, 0.0, 0.0) == 0.0
    assert arc_fitness(0.0, 0.0, 1.0) == pytest.approx(-1.0)


@given(finite, finite, st.floats(-20.0, 20.0, allow_nan=False))
def test_fitness_range(x: float, y: float, yaw: float) -> None:
    assert -PI <= arc_fitness(x, y, yaw) <= 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_fitness_refuses_non_finite(bad: float) -> None:
    with pytest.raises(ValueError, match="must be finite"):
        arc_fitness(bad, 0.0, 0.0)


def test_descriptor_translated_start() -> None:
    start = Pose2D(1.0, 2.0, 0.0)
    np.testing.assert_allclose(descriptor(start, Pose2D(1.3, 1.9, 0.0)), [0.3, -0.1])


def test_descriptor_rotated_start() -> None:
    start = Pose2D(0.0, 0.0, PI / 2)  # facing +y
    np.testing.assert_allclose(descriptor(start, Pose2D(0.0, 0.5, 0.0)), [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(descriptor(start, Pose2D(-0.2, 0.0, 0.0)), [0.0, 0.2], atol=1e-12)


def test_descriptor_rotated_and_translated_start() -> None:
    start = Pose2D(1.0, -1.0, -3 * PI / 4)
    end = start.compose(Pose2D(0.25, -0.1, 0.3))
    np.testing.assert_allclose(descriptor(start, end), [0.25, -0.1], atol=1e-12)


@given(finite, finite, finite, finite, finite, finite)
def test_relative_and_compose_are_inverse(x0, y0, a0, x1, y1, a1) -> None:
    origin, pose = Pose2D(x0, y0, a0), Pose2D(x1, y1, a1)
    back = origin.compose(pose.relative_to(origin))
    assert back.x_m == pytest.approx(x1, abs=1e-9)
    assert back.y_m == pytest.approx(y1, abs=1e-9)
    assert abs(wrap_angle(back.yaw_rad - a1 + 1.0) - 1.0) < 1e-9  # offset: away from the cut


def test_wrap_angle() -> None:
    assert wrap_angle(3 * PI / 2) == pytest.approx(-PI / 2)
    assert wrap_angle(-3 * PI / 2) == pytest.approx(PI / 2)
    np.testing.assert_allclose(
        wrap_angle(np.array([0.0, 2 * PI, 7.0])), [0.0, 0.0, 7.0 - 2 * PI], atol=1e-12
    )


def test_quaternion_helpers_match_scipy() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = Rotation.random(random_state=rng).as_quat()
        yaw, pitch, roll = Rotation.from_quat(q).as_euler("ZYX")
        np.testing.assert_allclose(euler_from_quaternion(q), (roll, pitch, yaw), atol=1e-9)
        assert yaw_from_quaternion(q) == pytest.approx(yaw)
        body_z = Rotation.from_quat(q).apply([0.0, 0.0, 1.0])
        assert tilt_from_quaternion(q) == pytest.approx(math.acos(body_z[2]), abs=1e-7)
        r = rng.normal(size=3)
        same = np.dot(quaternion_from_rotation_vector(r), Rotation.from_rotvec(r).as_quat())
        assert abs(same) == pytest.approx(1.0)  # q and -q are the same rotation
        p = Rotation.random(random_state=rng).as_quat()
        product = quaternion_multiply(p, q)
        expected = (Rotation.from_quat(p) * Rotation.from_quat(q)).as_quat()
        assert abs(np.dot(product, expected)) == pytest.approx(1.0)
