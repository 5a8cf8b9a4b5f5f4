"""rfqd_rt.recovery: modes with hysteresis, the homing choice, the controller update."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfqd_rt.archive import AddStatus, UnstructuredArchive
from rfqd_rt.pose import Pose2D
from rfqd_rt.recovery import (
    MAX_FIRST_STEPS,
    Mode,
    RecoveryPolicy,
    passed_over,
    update_controller,
    with_passed_over,
)


def policy() -> RecoveryPolicy:
    return RecoveryPolicy(exploration_radius_m=0.5, recovery_radius_m=0.75, beta_m=0.3)


def archive_of(
    displacements: list[tuple[float, float]],
    fitness: float = -1.0,
    turns: list[float] | None = None,
) -> UnstructuredArchive:
    """Elites with these displacements (m) and heading changes (rad, default 0)."""
    a = UnstructuredArchive(l=0.01, k=3, eps=0.1, descriptor_dim=2, genotype_dim=24, extra_dim=1)
    for i, d in enumerate(displacements):
        a.add(np.full(24, i / 10), fitness, d, [0.0 if turns is None else turns[i]])
    return a


def test_modes_follow_the_zones_with_a_beta_buffer() -> None:
    p = policy()
    assert p.update(Pose2D(0.1, 0.0, 0.0)) is Mode.EXPLORE
    assert p.update(Pose2D(0.49, 0.0, 0.0)) is Mode.EXPLORE
    assert p.update(Pose2D(0.51, 0.0, 0.0)) is Mode.RECOVER
    # Back inside the zone but not past the beta buffer (0.5 - 0.3 = 0.2 m): keep recovering.
    assert p.update(Pose2D(0.4, 0.0, 0.0)) is Mode.RECOVER
    assert p.update(Pose2D(0.21, 0.0, 0.0)) is Mode.RECOVER
    assert p.update(Pose2D(0.19, 0.0, 0.0)) is Mode.EXPLORE


def test_outside_the_recovery_ring_is_stop() -> None:
    p = policy()
    assert p.update(Pose2D(0.0, 0.76, 0.0)) is Mode.STOP
    q = policy()
    q.update(Pose2D(0.6, 0.0, 0.0))
    assert q.update(Pose2D(0.8, 0.0, 0.0)) is Mode.STOP


def test_chooses_the_controller_that_homes() -> None:
    # The robot at (0.6, 0) facing +x: walking *back* 0.5 m brings it nearest the centre.
    archive = archive_of([(0.2, 0.0), (-0.5, 0.0), (0.0, 0.3), (-0.2, 0.1)])
    assert policy().choose(Pose2D(0.6, 0.0, 0.0), archive).index == 1
    # Facing the centre (-x): walking forward is what homes now.
    archive = archive_of([(0.55, 0.0), (-0.5, 0.0), (0.0, 0.3)])
    assert policy().choose(Pose2D(0.6, 0.0, math.pi), archive).index == 0


def test_looks_two_controllers_ahead_when_none_homes_alone() -> None:
    # At (0.6, 0) facing away from the centre: walking forward goes outwards, the small
    # step barely moves; turning on the spot by pi and then walking forward gets back.
    archive = archive_of([(0.3, 0.0), (0.02, 0.0), (0.0, 0.0)], turns=[0.0, 0.0, np.pi])
    pose = Pose2D(0.6, 0.0, 0.0)
    greedy = int(np.argmin([np.hypot(0.6 + 0.3, 0), np.hypot(0.62, 0), 0.6]))
    assert greedy == 2  # greedy would also "stand still"...
    choice = policy().choose(pose, archive)
    assert choice.index == 2  # ...here the turn is the right first step
    assert choice.makes_progress
    # With a controller that walks back on its own, it is chosen directly.
    archive = archive_of([(0.3, 0.0), (-0.5, 0.0), (0.0, 0.0)], turns=[0.0, 0.0, np.pi])
    assert policy().choose(pose, archive).index == 1


def test_prefers_a_turn_over_a_barely_better_step() -> None:
    # Facing away at (0.55, 0): a 3 cm step back is the best single step (0.52 m), but a
    # quarter turn right (now facing -y) then a 0.45 m walk to the robot's right (-x)
    # ends 0.10 m from the centre.
    archive = archive_of([(-0.03, 0.0), (0.0, 0.0), (0.0, -0.45)], turns=[0.0, -np.pi / 2, 0.0])
    assert policy().choose(Pose2D(0.55, 0.0, 0.0), archive).index == 1


def test_says_when_nothing_in_the_archive_makes_progress() -> None:
    # Facing away at (0.6, 0) with controllers that only walk forward: nothing homes.
    archive = archive_of([(0.1, 0.0), (0.3, 0.05)])
    choice = policy().choose(Pose2D(0.6, 0.0, 0.0), archive)
    assert not choice.makes_progress
    assert choice.best_distance_m > choice.current_distance_m == pytest.approx(0.6)


def test_passes_over_the_elites_it_is_told_would_tip_the_robot() -> None:
    # At (0.6, 0) facing +x: walking back 0.5 m homes best, 0.35 m back is next.
    archive = archive_of([(0.2, 0.0), (-0.5, 0.0), (-0.35, 0.0)])
    pose = Pose2D(0.6, 0.0, 0.0)
    assert policy().choose(pose, archive).index == 1
    choice = policy().choose(pose, archive, excluded=np.array([False, True, False]))
    assert choice is not None
    assert choice.index == 2
    assert choice.best_distance_m == pytest.approx(0.1)  # the 0.35 m step twice
    # The two-step lookahead starts from an allowed elite only: the turn is excluded, so
    # no pair through it is chosen, and what is left makes no progress.
    turns = archive_of([(0.3, 0.0), (0.0, 0.0)], turns=[0.0, np.pi])
    assert policy().choose(pose, turns).index == 1
    rest = policy().choose(pose, turns, excluded=np.array([False, True]))
    assert rest is not None
    assert rest.index == 0
    assert not rest.makes_progress
    assert policy().choose(pose, archive, excluded=np.ones(3, dtype=bool)) is None
    with pytest.raises(ValueError, match=r"excluded has shape \(2,\): need \(3,\)"):
        policy().choose(pose, archive, excluded=np.zeros(2, dtype=bool))


def test_first_steps_are_what_the_choice_picks_from_nearest_first() -> None:
    archive = archive_of([(0.2, 0.0), (-0.5, 0.0), (-0.35, 0.0)])
    np.testing.assert_array_equal(policy().first_steps(Pose2D(0.6, 0.0, 0.0), archive), [1, 2, 0])
    grid = [(-0.02 * (i % 20), 0.02 * (i // 20)) for i in range(MAX_FIRST_STEPS + 20)]
    many = archive_of(grid)
    assert len(many) == len(grid)
    pose = Pose2D(0.6, 0.0, 0.0)
    steps = policy().first_steps(pose, many)
    assert len(steps) == MAX_FIRST_STEPS
    ends = np.hypot(0.6 + many.descriptors[:, 0], many.descriptors[:, 1])
    assert np.all(np.diff(ends[steps]) >= 0)
    assert ends[steps].max() <= np.delete(ends, steps).min()


def test_recovery_needs_an_archive() -> None:
    with pytest.raises(ValueError, match="non-empty archive"):
        policy().choose(Pose2D(0.6, 0.0, 0.0), archive_of([]))


def test_zone_geometry_is_validated() -> None:
    with pytest.raises(ValueError, match="zones"):
        RecoveryPolicy(exploration_radius_m=0.5, recovery_radius_m=0.4, beta_m=0.1)


def test_update_blends_and_re_judges() -> None:
    archive = archive_of([(0.2, 0.0), (-0.3, 0.3)], fitness=-1.0, turns=[3.0, 0.0])
    entry = int(archive.ids[0])
    result = update_controller(archive, 0, -0.5, np.array([0.1, 0.1]), -3.0, alpha=0.8)
    assert result.status is AddStatus.KEPT  # moved to where it now walks
    assert result.id == entry
    i = archive.index_of(entry)
    assert archive.fitnesses[i] == pytest.approx(0.2 * -1.0 + 0.8 * -0.5)
    np.testing.assert_allclose(archive.descriptors[i], [0.2 * 0.2 + 0.8 * 0.1, 0.8 * 0.1])
    # The heading blends the short way round: from 3.0 towards -3.0 through pi.
    step = (2 * np.pi - 6.0) * 0.8
    assert archive.extras[i, 0] == pytest.approx(
        float(np.remainder(3.0 + step + np.pi, 2 * np.pi) - np.pi)
    )


def test_update_can_drop_a_controller_that_now_walks_into_a_better_ones_niche() -> None:
    archive = UnstructuredArchive(l=0.05, k=3, eps=0.1, descriptor_dim=2, genotype_dim=24)
    archive.add(np.zeros(24), -0.1, [0.0, 0.0])  # a good elite at the origin
    moving = archive.add(np.ones(24), -2.0, [0.4, 0.0])  # an archive without extras works too
    result = update_controller(archive, moving.index, -2.0, np.array([0.0, 0.0]), alpha=1.0)
    assert result.status is AddStatus.REJECTED
    assert len(archive) == 1


def test_alpha_is_validated() -> None:
    archive = archive_of([(0.2, 0.0)])
    with pytest.raises(ValueError, match="alpha"):
        update_controller(archive, 0, -1.0, np.zeros(2), alpha=1.5)


def test_a_plans_reason_says_how_many_elites_it_passed_over() -> None:
    assert with_passed_over("recovery", 0) == "recovery"
    assert with_passed_over("recovery", 3) == "recovery (passed over 3 predicted to tip)"
    for reason in ("recovery", "no safe candidate", "recovery: new controller"):
        assert passed_over(with_passed_over(reason, 12)) == 12
        assert passed_over(reason) == 0


def test_an_elites_image_homes_where_the_elite_cannot() -> None:
    from rfqd_rt.symmetry import GaitImage

    walker = archive_of([(0.2, 0.0)])  # one elite: 0.2 m straight ahead, no turn
    for pose, expected_end in (
        (Pose2D(0.6, 0.0, 0.0), (0.4, 0.0)),  # facing away: a half turn walks it back
        (Pose2D(0.6, 0.0, math.pi / 2), (0.4, 0.0)),  # facing +y: a quarter turn, leftwards
    ):
        assert not policy().choose(pose, walker).makes_progress
        image = policy().choose_image(pose, walker)
        assert image is not None
        assert image.makes_progress
        assert image.index == 0
        assert image.image != GaitImage(False, 0)
        assert image.best_distance_m == pytest.approx(0.4)
        assert image.current_distance_m == pytest.approx(0.6)
        end = pose.compose(Pose2D(*image.descriptor_m, image.heading_change_rad))
        assert (end.x_m, end.y_m) == pytest.approx(expected_end, abs=1e-12)
    # A turning elite's images turn: the mirror turns the other way.
    turner = archive_of([(0.0, 0.2)], turns=[0.5])
    image = policy().choose_image(Pose2D(0.0, 0.6, 0.0), turner)  # it walks left, outwards
    assert image is not None
    assert image.best_distance_m == pytest.approx(0.4)
    assert image.heading_change_rad == pytest.approx(-0.5 if image.image.mirrored else 0.5)
    assert policy().choose_image(Pose2D(0.6, 0.0, 0.0), archive_of([])) is None
