"""rfqd_rt.rte: the repertoire's GP and the choice of action."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfqd_rt.maze import Box, Maze
from rfqd_rt.planning import OccupancyGrid
from rfqd_rt.pose import Pose2D
from rfqd_rt.rte import (
    RepertoireGP,
    censored_outcome,
    choose_action,
    distinct_directions,
    outcome_vector,
    path_to_end,
)

# A hand-made repertoire: forward, backward, left, right 0.2 m, and a short forward step.
DESCRIPTORS = np.array([[0.2, 0.0], [-0.2, 0.0], [0.0, 0.2], [0.0, -0.2], [0.05, 0.0]])
TURNS = np.array([0.0, 0.0, 0.5, -0.5, 0.0])
OUTCOMES = np.stack(
    [outcome_vector(d[0], d[1], t) for d, t in zip(DESCRIPTORS, TURNS, strict=True)]
)


def gp() -> RepertoireGP:
    return RepertoireGP(DESCRIPTORS, OUTCOMES, length_scale_m=0.1, signal_var_m2=0.01,
                        heading_signal_var=0.1, noise_var=1e-4)  # fmt: skip


def open_grid() -> OccupancyGrid:
    m = Maze(name="t", x_min=-1, x_max=1, y_min=-1, y_max=1, start=Pose2D(0, 0, 0),
             goal=(0.5, 0.0), walls=())  # fmt: skip
    return OccupancyGrid.from_maze(m, resolution_m=0.02, inflate_m=0.0)


def test_with_nothing_observed_the_prediction_is_the_archive() -> None:
    np.testing.assert_array_equal(gp().mean(), OUTCOMES)


def test_an_observation_pulls_that_controller_and_its_neighbours_towards_it() -> None:
    model = gp()
    model.observe(0, outcome_vector(0.1, 0.05, 0.0))  # forward went half as far (a bad leg)
    mean = model.mean()
    assert mean[0, 0] == pytest.approx(0.1, abs=0.01)
    assert mean[0, 1] == pytest.approx(0.05, abs=0.01)
    # The short step, 0.15 m away in descriptor space, moves the same way, less...
    shift = OUTCOMES[4, 0] - mean[4, 0]
    assert 0.0 < shift < 0.5 * (OUTCOMES[0, 0] - mean[0, 0])
    # ...the opposite controller, 0.4 m (4 length scales) away, all but not at all.
    np.testing.assert_allclose(mean[1], OUTCOMES[1], atol=1e-4)
    model.observe(0, outcome_vector(0.1, 0.05, 0.0))
    assert model.observations == 2


def test_the_obvious_controller_is_chosen() -> None:
    choice = choose_action(Pose2D(0.0, 0.0, 0.0), OUTCOMES, (0.2, 0.0), open_grid())
    assert choice is not None
    assert choice.index == 0
    # Facing +y, "left" in the robot's frame is -x in the world.
    choice = choose_action(Pose2D(0.0, 0.0, math.pi / 2), OUTCOMES, (-0.2, 0.0), open_grid())
    assert choice is not None
    assert choice.index == 2
    assert choice.predicted_end.x_m == pytest.approx(-0.2)
    assert choice.predicted_end.yaw_rad == pytest.approx(math.pi / 2 + 0.5)


def test_a_move_through_a_wall_is_never_chosen() -> None:
    m = Maze(name="t", x_min=-1, x_max=1, y_min=-1, y_max=1, start=Pose2D(0, 0, 0),
             goal=(0.5, 0.0), walls=(Box(0.1, -0.5, 0.12, 0.5),))  # fmt: skip
    grid = OccupancyGrid.from_maze(m, resolution_m=0.02, inflate_m=0.02)
    choice = choose_action(Pose2D(0.0, 0.0, 0.0), OUTCOMES, (0.3, 0.0), grid)
    assert choice is not None
    assert choice.index == 4  # the short step stops before the wall; forward would cross it
    boxed = Maze(name="t", x_min=-0.04, x_max=0.04, y_min=-0.04, y_max=0.04,
                 start=Pose2D(0, 0, 0), goal=(0.0, 0.0), walls=())  # fmt: skip
    tiny = OccupancyGrid.from_maze(boxed, resolution_m=0.01, inflate_m=0.0)
    assert choose_action(Pose2D(0.0, 0.0, 0.0), OUTCOMES, (0.3, 0.0), tiny) is None


def test_a_controller_not_allowed_is_never_chosen() -> None:
    pose = Pose2D(0.0, 0.0, 0.0)
    best = choose_action(pose, OUTCOMES, (0.2, 0.0), open_grid())
    assert best is not None
    allowed = np.ones(len(OUTCOMES), dtype=bool)
    allowed[best.index] = False
    other = choose_action(pose, OUTCOMES, (0.2, 0.0), open_grid(), allowed=allowed)
    assert other is not None
    assert other.index != best.index
    none = np.zeros(len(OUTCOMES), dtype=bool)
    assert choose_action(pose, OUTCOMES, (0.2, 0.0), open_grid(), allowed=none) is None
    with pytest.raises(ValueError, match="allowed: shape"):
        choose_action(pose, OUTCOMES, (0.2, 0.0), open_grid(), allowed=np.ones(2, dtype=bool))


def test_a_path_is_brought_to_its_predicted_end_by_a_shift_growing_with_time() -> None:
    path = np.array([[0.05, 0.05], [0.1, 0.05], [0.2, 0.0]])
    moved = path_to_end(path, np.array([0.2, 0.3]))
    np.testing.assert_allclose(moved[-1], [0.2, 0.3])
    np.testing.assert_allclose(moved[0], [0.05, 0.05 + 0.3 / 3])
    np.testing.assert_allclose(path_to_end(path, path[-1]), path)


def curved_paths() -> np.ndarray:
    """Each hand-made controller's path, (5, 8, 2): forward bows 0.15 m to the left on the
    way (the others straight)."""
    share = np.linspace(1 / 8, 1.0, 8)[:, None]
    paths = share[None] * DESCRIPTORS[:, None, :]
    paths[0, :, 1] += 0.15 * np.sin(np.pi * share[:, 0])
    return paths


def test_a_move_is_checked_along_its_path_brought_to_the_predicted_end() -> None:
    # A wall to the left of the forward move, clear of its chord but not of its bow.
    m = Maze(name="t", x_min=-1, x_max=1, y_min=-1, y_max=1, start=Pose2D(0, 0, 0),
             goal=(0.5, 0.0), walls=(Box(0.05, 0.08, 0.15, 0.12),))  # fmt: skip
    grid = OccupancyGrid.from_maze(m, resolution_m=0.01, inflate_m=0.0)
    pose = Pose2D(0.0, 0.0, 0.0)
    line = choose_action(pose, OUTCOMES, (0.2, 0.0), grid)
    assert line is not None
    assert line.index == 0
    along = choose_action(pose, OUTCOMES, (0.2, 0.0), grid, paths_m=curved_paths())
    assert along is not None
    assert along.index == 4
    assert along.free_candidates == line.free_candidates - 1
    # Turned a half turn, the same bow goes to the right in the world: the wall is then
    # to the left of a move to -x, so it is the wall at y = -0.1 that the bow meets.
    turned = Pose2D(0.0, 0.0, math.pi)
    assert choose_action(turned, OUTCOMES, (-0.2, 0.0), grid, paths_m=curved_paths()).index == 0
    mirrored = Maze(name="t", x_min=-1, x_max=1, y_min=-1, y_max=1, start=Pose2D(0, 0, 0),
                    goal=(0.5, 0.0), walls=(Box(-0.15, -0.12, -0.05, -0.08),))  # fmt: skip
    mirror_grid = OccupancyGrid.from_maze(mirrored, resolution_m=0.01, inflate_m=0.0)
    assert choose_action(turned, OUTCOMES, (-0.2, 0.0), mirror_grid,
                         paths_m=curved_paths()).index == 4  # fmt: skip
    # Predicted (the GP) to end 0.2 m to the right, the path is shifted with it, and its
    # bow passes below the wall.
    lower = OUTCOMES.copy()
    lower[0, 1] = -0.2
    low = choose_action(pose, lower, (0.2, -0.2), grid, paths_m=curved_paths())
    assert low is not None
    assert low.index == 0
    # Unknown paths (NaN) are checked as lines.
    unknown = curved_paths()
    unknown[0] = np.nan
    assert choose_action(pose, OUTCOMES, (0.2, 0.0), grid, paths_m=unknown).index == 0
    with pytest.raises(ValueError, match="paths_m: shape"):
        choose_action(pose, OUTCOMES, (0.2, 0.0), grid, paths_m=np.zeros((5, 8)))


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="need \\(5, 4\\)"):
        RepertoireGP(DESCRIPTORS, OUTCOMES[:, :2], length_scale_m=0.1, signal_var_m2=0.01,
                     heading_signal_var=0.1, noise_var=1e-3)  # fmt: skip
    with pytest.raises(IndexError, match="the repertoire has 5"):
        gp().observe(7, OUTCOMES[0])


def test_the_end_point_variance_is_the_prior_far_from_observations_and_small_at_one() -> None:
    model = gp()
    np.testing.assert_allclose(model.displacement_var_m2(), 2 * 0.01)
    model.observe(0, outcome_vector(0.2, 0.0, 0.0))
    var = model.displacement_var_m2()
    # At the observed controller: about twice the noise; 0.2 m away (2 length scales): the
    # prior, barely touched; the short step 0.15 m away is in between.
    assert var[0] == pytest.approx(2 * 1e-4, rel=0.05)
    assert var[1] == pytest.approx(2 * 0.01, rel=1e-3)
    assert var[0] < var[4] < var[1]


def test_uncertainty_makes_a_seen_controller_beat_an_untried_one_that_looks_closer() -> None:
    descriptors = np.array([[0.30, 0.0], [0.25, 0.2]])  # both far from each other
    outcomes = np.stack([outcome_vector(*d, 0.0) for d in descriptors])
    model = RepertoireGP(descriptors, outcomes, length_scale_m=0.05, signal_var_m2=0.01,
                         heading_signal_var=0.1, noise_var=1e-4)  # fmt: skip
    model.observe(0, outcome_vector(0.30, 0.0, 0.0))  # the robot did what the record says
    pose, waypoint = Pose2D(0.0, 0.0, 0.0), (0.27, 0.12)  # 0.12 m from 0, 0.08 m from 1
    var = model.displacement_var_m2()
    by_mean = choose_action(pose, model.mean(), waypoint, open_grid(), displacement_var_m2=var)
    assert by_mean is not None
    assert by_mean.index == 1  # weight 0: the record nearest the waypoint, as RTE
    careful = choose_action(pose, model.mean(), waypoint, open_grid(),
                            displacement_var_m2=var, uncertainty_weight=1.0)  # fmt: skip
    assert careful is not None
    assert careful.index == 0
    assert careful.end_std_m == pytest.approx(math.sqrt(2e-4), rel=0.05)
    with pytest.raises(ValueError, match="uncertainty_weight"):
        choose_action(pose, model.mean(), waypoint, open_grid(), uncertainty_weight=-1.0)
    with pytest.raises(ValueError, match="displacement_var_m2"):
        choose_action(pose, model.mean(), waypoint, open_grid(), displacement_var_m2=var[:1])


def test_a_move_clear_of_the_walls_beats_a_closer_one_along_a_wall() -> None:
    # A wall along y = 0.25..0.27; the waypoint (0.2, 0.1) is in the open.
    m = Maze(name="t", x_min=-1, x_max=1, y_min=-1, y_max=1, start=Pose2D(0, 0, 0),
             goal=(0.5, 0.0), walls=(Box(-1.0, 0.25, 1.0, 0.27),))  # fmt: skip
    moves = OccupancyGrid.from_maze(m, resolution_m=0.02, inflate_m=0.05)
    clear = OccupancyGrid.from_maze(m, resolution_m=0.02, inflate_m=0.18)  # y > 0.07 blocked
    # 0 lands 0.06 m from the waypoint, 0.09 m from the wall; 1 lands 0.08 m from it and
    # stays 0.23 m clear; 2 lands 0.10 m from it, clear too; 3 ends clear (y = 0.02) but its
    # straight move passes y = 0.10, 0.15 m from the wall.
    descriptors = np.array([[0.2, 0.16], [0.2, 0.02], [0.28, 0.04], [0.3, 0.02]])
    outcomes = np.stack([outcome_vector(*d, 0.0) for d in descriptors])
    pose, waypoint = Pose2D(0.0, 0.0, 0.0), (0.2, 0.1)
    nearest = choose_action(pose, outcomes, waypoint, moves)
    assert nearest is not None
    assert nearest.index == 0
    careful = choose_action(pose, outcomes, waypoint, moves, clear_grid=clear)
    assert careful is not None
    assert careful.index == 1  # the best of the moves that keep clear of the inflated wall
    assert careful.free_candidates == 4
    # From (0.1, 0.08), just inside the band: 0 lands nearest (0.2, 0.08) but stays in the
    # band; 1 leaves it at once, and leaving the band counts as clear (as for segment_free).
    inside = Pose2D(0.1, 0.08, 0.0)
    descriptors = np.array([[0.1, 0.0], [0.05, -0.06], [0.2, -0.08]])
    outcomes = np.stack([outcome_vector(*d, 0.0) for d in descriptors])
    waypoint = (0.22, 0.06)
    along = choose_action(inside, outcomes, waypoint, moves)
    assert along is not None
    assert along.index == 0
    out = choose_action(inside, outcomes, waypoint, moves, clear_grid=clear)
    assert out is not None
    assert out.index == 1
    # No move stays clear: the best free move, as without clear_grid.
    cramped = OccupancyGrid.from_maze(m, resolution_m=0.02, inflate_m=0.5)
    fallback = choose_action(pose, outcomes, waypoint, moves, clear_grid=cramped)
    assert fallback is not None
    assert fallback.index == choose_action(pose, outcomes, waypoint, moves).index


def test_a_noisier_observation_moves_the_predictions_less() -> None:
    blocked = outcome_vector(0.0, 0.0, 0.0)  # forward, against a wall: did not move
    trusted, doubted = gp(), gp()
    trusted.observe(0, blocked)
    doubted.observe(0, blocked, noise_var=0.01)  # 100 times the GP's noise_var
    # The observed controller: pulled to the wall's 0 by the trusted observation, barely
    # half-way by the doubted one (prior variance 0.01 = its noise); its neighbour less still.
    assert trusted.mean()[0, 0] == pytest.approx(0.0, abs=0.01)
    assert doubted.mean()[0, 0] == pytest.approx(0.1, abs=0.01)
    assert OUTCOMES[4, 0] - doubted.mean()[4, 0] < 0.6 * (OUTCOMES[4, 0] - trusted.mean()[4, 0])
    assert doubted.displacement_var_m2()[0] > trusted.displacement_var_m2()[0]
    with pytest.raises(ValueError, match="noise_var"):
        gp().observe(0, blocked, noise_var=0.0)


def test_a_blocked_move_is_learned_only_where_the_wall_cannot_explain_it() -> None:
    east = np.array([[1.0, 0.0]])  # a wall ahead (+x), in the action's start frame
    # Predicted 0.2 m ahead and 0.1 m left; stopped by the wall at 0.05 m, 0.12 m left.
    learned = censored_outcome(outcome_vector(0.2, 0.1, 0.0), outcome_vector(0.05, 0.12, 0.3),
                               east)  # fmt: skip
    np.testing.assert_allclose(learned[:2], [0.2, 0.12])  # into the wall: the prediction's
    np.testing.assert_allclose(learned[2:], outcome_vector(0, 0, 0.3)[2:])  # the turn seen
    # Predicted to back away from the wall but it drifted into it: that is the controller's.
    drifted = censored_outcome(outcome_vector(-0.1, 0.0, 0.0), outcome_vector(0.04, 0.0, 0.0),
                               east)  # fmt: skip
    np.testing.assert_allclose(drifted[:2], [0.04, 0.0])
    # A corner (walls ahead and to the left): both shortfalls are the walls'.
    corner = censored_outcome(outcome_vector(0.2, 0.2, 0.0), outcome_vector(0.02, 0.03, 0.0),
                              np.array([[1.0, 0.0], [0.0, 1.0]]))  # fmt: skip
    np.testing.assert_allclose(corner[:2], [0.2, 0.2])
    # No wall: the observation as it is.
    seen = outcome_vector(0.05, 0.12, 0.3)
    no_wall = np.zeros((0, 2))
    np.testing.assert_allclose(censored_outcome(outcome_vector(0.2, 0.1, 0), seen, no_wall), seen)


def test_a_censored_observation_keeps_its_measurement_for_where_the_wall_still_is() -> None:
    measured = outcome_vector(0.02, 0.0, 0.0)  # forward, stopped by a wall after 2 cm
    learned = censored_outcome(OUTCOMES[0], measured, np.array([[1.0, 0.0]]))
    model = gp()
    model.observe(0, learned, measured=measured)
    model.observe(2, OUTCOMES[2])  # uncensored: its measurement is what was learned
    # Elsewhere the controller is its record (the wall explained the shortfall) ...
    assert model.mean()[0, 0] == pytest.approx(0.2, abs=1e-3)
    # ... where the wall still is, it is what it did there, and so is its neighbour (the
    # short forward step, 0.15 m away in descriptor space) a little.
    there = model.mean(measured_at=[0])
    assert there[0, 0] == pytest.approx(0.02, abs=0.01)
    assert there[4, 0] < model.mean()[4, 0] - 0.01
    np.testing.assert_allclose(model.mean(measured_at=[1]), model.mean())
    np.testing.assert_allclose(model.mean_over_records([0]), there)


def test_contact_normals_collapse_to_one_direction_per_wall() -> None:
    tilt = math.radians(10)
    normals = np.array([[1.0, 0.0], [math.cos(tilt), math.sin(tilt)], [0.0, 1.0], [1.0, 0.0]])
    directions = distinct_directions(normals)
    assert directions.shape == (2, 2)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
    assert directions[0] @ np.array([1.0, 0.0]) > math.cos(math.radians(6))
    np.testing.assert_allclose(directions[1], [0.0, 1.0])
    assert distinct_directions(np.zeros((0, 2))).shape == (0, 2)


def test_the_affine_prior_teaches_every_controller_what_a_few_did() -> None:
    rng = np.random.default_rng(0)
    records = rng.uniform(-0.5, 0.5, size=(80, 2))  # a repertoire's recorded displacements
    outcomes = np.column_stack([records, np.ones(80), np.zeros(80)])

    def damaged(d: np.ndarray) -> np.ndarray:  # a leg gone: a quarter as far, bent 5 cm left
        return np.array([0.25 * d[0], 0.25 * d[1] + 0.05])

    def after(ridge: float, fits: bool, robot=damaged) -> RepertoireGP:  # type: ignore[no-untyped-def]
        model = RepertoireGP(records, outcomes, length_scale_m=0.05, signal_var_m2=0.01,
                             heading_signal_var=0.1, noise_var=1e-4,
                             prior_map_ridge=ridge)  # fmt: skip
        for i in range(10):
            model.observe(i, outcome_vector(*robot(records[i]), 0.0), fits_prior=fits)
        return model

    fixed, mapped = after(0.0, True), after(0.05, True)
    assert mapped.uses_mapped_prior
    assert not fixed.uses_mapped_prior

    def error_m(model: RepertoireGP) -> float:  # over the 70 controllers never executed
        truth = np.stack([damaged(d) for d in records[10:]])
        return float(np.median(np.hypot(*(model.mean()[10:, :2] - truth).T)))

    assert error_m(mapped) < 0.02 < 0.05 < error_m(fixed)  # the fixed prior: the records
    np.testing.assert_allclose(mapped.mean()[:, 2:], fixed.mean()[:, 2:])  # heading: the GP's
    np.testing.assert_allclose(mapped.mean_over_records(), fixed.mean())  # kept beside it
    # Outcomes a wall bent (fits_prior False) teach their neighbours only, as before.
    np.testing.assert_allclose(after(0.05, False).mean(), fixed.mean())
    # An intact robot that does what the records say keeps the records; one that falls a
    # little short of them (the archive's records are its best evaluations) too: the GP
    # over the records expects misses of its own size (2 x gp_signal_var_m2 untried).
    intact = after(0.05, True, robot=lambda d: d)
    assert not intact.uses_mapped_prior
    np.testing.assert_allclose(intact.mean(), outcomes, atol=1e-9)
    short = after(0.05, True, robot=lambda d: 0.85 * d + rng.normal(0, 0.02, 2))
    assert not short.uses_mapped_prior
    with pytest.raises(ValueError, match="prior_map_ridge = -1"):
        RepertoireGP(records, outcomes, length_scale_m=0.1, signal_var_m2=0.01,
                     heading_signal_var=0.1, noise_var=1e-4, prior_map_ridge=-1)  # fmt: skip
