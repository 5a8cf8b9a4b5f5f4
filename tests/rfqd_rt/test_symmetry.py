"""rfqd_rt.symmetry: the Qutee's mirror image and quarter turns of states, actions and
transitions, and a gait's images."""

from __future__ import annotations

import numpy as np
import pytest

from rfqd_rt.config import parse_config
from rfqd_rt.controller import JOINT_NAMES, PeriodicGaitController, joint_target_table
from rfqd_rt.model import Transitions, model_targets
from rfqd_rt.symmetry import (
    GAIT_IMAGES,
    GaitImage,
    image_genotypes,
    image_outcomes,
    image_transitions,
    images_per_epoch,
    mirror_actions,
    mirror_joints,
    mirror_states,
    mirrored,
    training_images,
    turn_actions,
    turn_states,
)
from tests.helpers import bench_module


def test_the_mirror_swaps_left_and_right_legs_and_turns_shoulders_the_other_way() -> None:
    q = np.arange(1.0, 13.0)  # a distinct angle per joint
    image = dict(zip(JOINT_NAMES, mirror_joints(q), strict=True))
    source = dict(zip(JOINT_NAMES, q, strict=True))
    for leg, other in ((1, 4), (2, 3), (3, 2), (4, 1)):
        assert image[f"leg{leg}_shoulder"] == -source[f"leg{other}_shoulder"]
        assert image[f"leg{leg}_elbow"] == source[f"leg{other}_elbow"]
        assert image[f"leg{leg}_wrist"] == source[f"leg{other}_wrist"]


def test_each_map_is_its_own_inverse_and_keeps_shapes() -> None:
    rng = np.random.default_rng(0)
    states, actions = rng.normal(size=(5, 7, 37)), rng.normal(size=(5, 7, 24))
    assert mirror_states(states).shape == states.shape
    np.testing.assert_array_equal(mirror_states(mirror_states(states)), states)
    np.testing.assert_array_equal(mirror_actions(mirror_actions(actions)), actions)
    assert not np.allclose(mirror_states(states), states)
    with pytest.raises(ValueError, match="must be 37"):
        mirror_states(np.zeros((2, 36)))
    with pytest.raises(ValueError, match="must be 24"):
        mirror_actions(np.zeros((2, 12)))


def test_a_mirrored_transition_moves_to_the_other_side_and_turns_the_other_way() -> None:
    s = np.zeros((1, 37))
    s[0, 3] = 1.0  # heading +x
    moved = s.copy()
    moved[0, :2] = (0.1, 0.05)  # forward and to the left
    yaw = 0.2
    moved[0, 3:5] = (np.cos(yaw), np.sin(yaw))  # turning left
    moved[0, 5] = 0.1  # rolling
    t = Transitions(s, np.zeros((1, 24)), moved)
    original, image = model_targets(t.states, t.next_states), mirrored(t)
    flipped = model_targets(image.states, image.next_states)
    np.testing.assert_allclose(flipped[0, :3], original[0, :3] * (1, -1, -1))  # dx, -dy, -turn
    np.testing.assert_allclose(image.next_states[0, 5], -0.1)


def test_four_quarter_turns_are_none_and_a_turn_is_undone_by_the_opposite_one() -> None:
    rng = np.random.default_rng(5)
    states, actions = rng.normal(0.0, 0.3, size=(6, 37)), rng.normal(size=(6, 24))
    yaw = rng.uniform(-np.pi, np.pi, 6)
    states[:, 3], states[:, 4] = np.cos(yaw), np.sin(yaw)
    for k in (1, 2, 3):
        assert not np.allclose(turn_states(states, k), states)
        np.testing.assert_allclose(turn_states(turn_states(states, k), 4 - k), states, atol=1e-12)
        np.testing.assert_array_equal(turn_actions(turn_actions(actions, k), 4 - k), actions)
    twice = turn_states(turn_states(states, 1), 1)
    np.testing.assert_allclose(twice, turn_states(states, 2), atol=1e-12)
    np.testing.assert_array_equal(turn_states(states, 4), states)
    with pytest.raises(ValueError, match="must be 37"):
        turn_states(np.zeros((2, 36)), 1)
    with pytest.raises(ValueError, match="must be 24"):
        turn_actions(np.zeros((2, 12)), 1)


def test_a_quarter_turn_turns_the_motion_and_renames_the_legs() -> None:
    s = np.zeros(37)
    s[:3] = (0.3, 0.1, 0.12)
    s[3] = 1.0  # heading +x
    s[5], s[6] = 1e-4, -2e-4  # rolled right a hair, pitched nose up a hair
    s[7:10] = (0.2, 0.0, 0.01)
    s[10:13] = (1e-3, 2e-3, 0.5)  # roll, pitch and yaw rates
    s[13:] = np.arange(24.0)
    turned = turn_states(s, 1)
    np.testing.assert_allclose(turned[:3], (-0.1, 0.3, 0.12), atol=1e-12)  # counter-clockwise
    np.testing.assert_allclose(turned[3:5], (1.0, 0.0), atol=1e-6)  # the heading stays
    # Seen from a body frame turned a quarter back, the pitch becomes the roll and the roll
    # the opposite of the pitch (to first order: the attitude is turned exactly).
    np.testing.assert_allclose(turned[5:7], (2e-4, 1e-4), rtol=1e-3)
    np.testing.assert_allclose(turned[7:10], (0.0, 0.2, 0.01), atol=1e-12)
    np.testing.assert_allclose(turned[10:13], (-2e-3, 1e-3, 0.5), rtol=1e-3)
    # Leg 2 does what leg 1 did, leg 1 what leg 4 did, for angles and velocities alike.
    legs = turned[13:25].reshape(4, 3)
    np.testing.assert_array_equal(legs[1], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(legs[0], [9.0, 10.0, 11.0])
    np.testing.assert_array_equal(turned[25:28], [21.0, 22.0, 23.0])


def test_a_transitions_images_move_it_turned_and_keep_or_flip_its_turn() -> None:
    s = np.zeros((1, 37))
    s[0, 3] = 1.0
    moved = s.copy()
    moved[0, :2] = (0.1, 0.05)
    moved[0, 3:5] = (np.cos(0.2), np.sin(0.2))
    t = Transitions(s, np.zeros((1, 24)), moved)
    original = model_targets(t.states, t.next_states)[0]
    for image in GAIT_IMAGES:
        imaged = image_transitions(t, image)
        target = model_targets(imaged.states, imaged.next_states)[0]
        expected_end, expected_turn = image_outcomes(original[None, :2], original[None, 2], image)
        np.testing.assert_allclose(target[:2], expected_end[0], atol=1e-12)
        np.testing.assert_allclose(target[2], expected_turn[0], atol=1e-12)
    assert training_images(mirror=False, turns=False) == (GaitImage(False, 0),)
    assert training_images(mirror=True, turns=False) == (GaitImage(False, 0), GaitImage(True, 0))
    assert len(training_images(mirror=False, turns=True)) == 4
    assert training_images(mirror=True, turns=True) == GAIT_IMAGES


def test_images_per_epoch_is_all_of_them_or_the_limit() -> None:
    assert images_per_epoch(8, 0) == 8  # no limit
    assert images_per_epoch(8, 2) == 2
    assert images_per_epoch(2, 9) == 2  # never more than there are


class _Mirrored:
    """A controller whose every joint target is the mirror image of another's."""

    def __init__(self, inner: PeriodicGaitController, *, turn_shoulders: bool = True) -> None:
        self.inner = inner
        # Without turning the shoulders the other way: the legs swapped, nothing else.
        self.sign = np.tile([1.0 if turn_shoulders else -1.0, 1.0, 1.0], 4)

    def targets_at(self, t_s: float) -> np.ndarray:
        return mirror_joints(self.inner.targets_at(t_s)) * self.sign

    def starting_from(self, positions_rad: np.ndarray) -> _Mirrored:
        """Ramped in from ``positions_rad``: the inner controller from their mirror image."""
        ramped = _Mirrored(self.inner.starting_from(mirror_joints(positions_rad * self.sign)))
        ramped.sign = self.sign
        return ramped


def test_the_simulated_qutee_runs_the_mirrored_controller_as_the_mirror_image() -> None:
    from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
    from scheduler.execution import execute_controller
    from scheduler.pose_tracking import RunFrame
    from scheduler.runtime.clock import LoopClock, run_simulated

    truth = bench_module("model_accuracy").simulator_estimate  # the simulator's body state
    config = parse_config("", [])

    def states(controller) -> np.ndarray:  # type: ignore[no-untyped-def]
        with QuteeSimulation(config.sim) as world:
            robot = SimulatedQutee(world, config.robot)
            trace = []

            async def main() -> None:
                await robot.stand()
                frame = RunFrame(truth(world).pose2d())
                run = await execute_controller(
                    robot, controller, LoopClock(), control_hz=config.robot.control_hz,
                    duration_s=config.controller.execution_s,
                    observe_body=lambda: frame.body(truth(world)),
                )  # fmt: skip
                trace.append(run.states)

            run_simulated(main, world)
            return trace[0]

    gait = PeriodicGaitController(np.random.default_rng(0).random(24), config.controller)
    walked, image = states(gait), mirror_states(states(_Mirrored(gait)))
    assert np.linalg.norm(walked[-1, :2]) > 0.1  # it goes somewhere, off the x axis
    assert abs(walked[-1, 1]) > 0.1
    # Contacts differ by a hair (the repeatability floor of the same controller is ~2 cm).
    assert np.abs(walked[:, :2] - image[:, :2]).max() < 0.02
    assert np.abs(walked[:, 5:7] - image[:, 5:7]).max() < 0.05  # roll, pitch
    # Legs swapped but shoulders not turned the other way: not the mirror image.
    wrong = mirror_states(states(_Mirrored(gait, turn_shoulders=False)))
    assert np.abs(walked[-1, :2] - wrong[-1, :2]).max() > 0.05


def test_the_simulated_qutee_runs_a_turned_gait_as_the_turned_motion() -> None:
    from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
    from scheduler.execution import execute_controller
    from scheduler.pose_tracking import RunFrame
    from scheduler.runtime.clock import LoopClock, run_simulated

    truth = bench_module("model_accuracy").simulator_estimate  # the simulator's body state
    config = parse_config("", [])

    def states(genotype: np.ndarray) -> np.ndarray:
        with QuteeSimulation(config.sim) as world:
            robot = SimulatedQutee(world, config.robot)

            async def main() -> np.ndarray:
                await robot.stand()
                frame = RunFrame(truth(world).pose2d())
                run = await execute_controller(
                    robot, PeriodicGaitController(genotype, config.controller), LoopClock(),
                    control_hz=config.robot.control_hz, duration_s=config.controller.execution_s,
                    observe_body=lambda: frame.body(truth(world)),
                )  # fmt: skip
                return run.states

            return run_simulated(main, world)

    gait = np.random.default_rng(0).random(24)
    walked = states(gait)
    image = GaitImage(False, 1)
    imaged = image_genotypes(gait, image, samples=config.controller.samples_per_period)[0]
    ran, expected = states(imaged), turn_states(walked, 1)
    # Measured: 0.5 cm and 0.009 rad at most over the 5 s (the states' own noise floor).
    assert np.abs(ran[:, :2] - expected[:, :2]).max() < 0.02
    assert np.abs(ran[:, 5:7] - expected[:, 5:7]).max() < 0.05  # roll, pitch
    assert np.median(np.abs(ran[:, 10:13] - expected[:, 10:13])) < 0.05  # the rates
    assert np.abs(ran[:, 13:25] - expected[:, 13:25]).max() < 0.05  # the joints
    # Not turned, the attitude is another one entirely (legs renamed, the body not).
    assert np.abs(ran[:, 5:7] - walked[:, 5:7]).max() > 0.2


def test_an_image_of_a_gait_commands_the_image_of_its_joint_targets_exactly() -> None:
    config = parse_config("", []).controller
    genotypes = np.random.default_rng(3).random((40, 24))
    genotypes[0, [2, 5]] = (0.0, 1.0)  # duties at the ends: always down, always up
    genotypes[1, [1, 2]] = (0.995, 0.333)  # off the sample grid
    table = joint_target_table(genotypes, config)  # (n, samples, 12)
    assert GAIT_IMAGES[0] == GaitImage(False, 0)
    assert len(set(GAIT_IMAGES)) == 8
    for image in GAIT_IMAGES:
        imaged = image_genotypes(genotypes, image, samples=config.samples_per_period)
        assert imaged.shape == (40, 24)
        assert 0.0 <= imaged.min() <= imaged.max() <= 1.0
        expected = mirror_joints(table) if image.mirrored else table
        # Legs are numbered counter-clockwise: turned a quarter, leg j does what j - 1 did.
        expected = np.roll(expected.reshape(40, -1, 4, 3), image.quarter_turns, axis=2)
        np.testing.assert_array_equal(
            joint_target_table(imaged, config), expected.reshape(table.shape)
        )
    np.testing.assert_array_equal(
        image_genotypes(genotypes, GAIT_IMAGES[0], samples=100), genotypes
    )
    with pytest.raises(ValueError, match="outside"):
        image_genotypes(np.full(24, 1.5), GAIT_IMAGES[1], samples=100)


def test_an_images_predicted_end_is_the_image_of_the_end() -> None:
    ends, turns = np.array([[0.2, 0.1], [0.0, -0.3]]), np.array([0.5, -1.0])
    cases = {
        GaitImage(False, 0): ([[0.2, 0.1], [0.0, -0.3]], [0.5, -1.0]),
        GaitImage(False, 1): ([[-0.1, 0.2], [0.3, 0.0]], [0.5, -1.0]),  # counter-clockwise
        GaitImage(False, 2): ([[-0.2, -0.1], [0.0, 0.3]], [0.5, -1.0]),
        GaitImage(True, 0): ([[0.2, -0.1], [0.0, 0.3]], [-0.5, 1.0]),  # y and turn flip
        GaitImage(True, 1): ([[0.1, 0.2], [-0.3, 0.0]], [-0.5, 1.0]),  # mirrored, then turned
    }
    for image, (expected_ends, expected_turns) in cases.items():
        got_ends, got_turns = image_outcomes(ends, turns, image)
        np.testing.assert_allclose(got_ends, expected_ends, atol=1e-15)
        np.testing.assert_allclose(got_turns, expected_turns)
    assert str(GaitImage(True, 1)) == "mirrored, a quarter turn"


def test_the_simulated_qutee_walks_an_image_as_the_image_of_the_walk() -> None:
    from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
    from rfqd_rt.pose import Pose2D
    from rfqd_rt.task import descriptor
    from scheduler.execution import execute_controller
    from scheduler.runtime.clock import LoopClock, run_simulated

    config = parse_config("", [])

    def walk(genotype: np.ndarray) -> tuple[np.ndarray, float]:
        with QuteeSimulation(config.sim) as world:
            robot = SimulatedQutee(world, config.robot)

            async def main() -> tuple[Pose2D, Pose2D]:
                await robot.stand()
                start = world.base_pose().to_pose2d()
                await execute_controller(
                    robot, PeriodicGaitController(genotype, config.controller), LoopClock(),
                    control_hz=config.robot.control_hz, duration_s=config.controller.execution_s,
                )  # fmt: skip
                return start, world.base_pose().to_pose2d()

            start, end = run_simulated(main, world)
        return descriptor(start, end), end.relative_to(start).yaw_rad

    gait = np.random.default_rng(1).random(24)
    end, turn = walk(gait)
    assert np.hypot(*end) > 0.1  # it goes somewhere
    for image in (GaitImage(False, 1), GaitImage(True, 2)):
        imaged = image_genotypes(gait, image, samples=config.controller.samples_per_period)[0]
        predicted_end, predicted_turn = image_outcomes(end, np.array([turn]), image)
        image_end, image_turn = walk(imaged)
        # As close as the same gait run twice lands (~2 cm); a different direction entirely.
        assert np.hypot(*(image_end - predicted_end[0])) < 0.03
        assert abs(image_turn - predicted_turn[0]) < 0.15
        assert np.hypot(*(image_end - end)) > 0.1
