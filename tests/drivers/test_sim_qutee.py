"""drivers.qutee_urdf and drivers.sim_qutee: the model loads, stands, walks, is deterministic."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet
import pytest

from drivers.interface import RobotDriver
from drivers.qutee_urdf import QuteeGeometry, qutee_urdf
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt.config import ControllerConfig, RobotConfig, SimConfig
from rfqd_rt.controller import JOINT_NAMES, PeriodicGaitController
from rfqd_rt.pose import Pose2D
from scheduler.runtime.clock import run_simulated

SIM = SimConfig()
CONTROL_DT = 0.02


def run_controller(world: QuteeSimulation, genotype: np.ndarray, seconds: float = 5.0) -> list:
    """Execute a controller open loop at 50 Hz; returns the base pose after every tick."""
    controller = PeriodicGaitController(genotype, ControllerConfig())
    t0 = world.time_s
    poses = []
    for i in range(round(seconds / CONTROL_DT)):
        world.set_joint_targets(controller.targets_at(i * CONTROL_DT))
        world.advance_to(t0 + (i + 1) * CONTROL_DT)
        poses.append(world.base_pose())
    return poses


@pytest.fixture
def world():
    with QuteeSimulation(SIM) as w:
        w.advance_to(1.0)  # settle on the floor
        yield w


def test_urdf_declares_twelve_revolute_joints_with_the_design_limits() -> None:
    root = ET.fromstring(qutee_urdf())
    joints = root.findall("joint")
    assert [j.get("name") for j in joints if j.get("type") == "revolute"] == list(JOINT_NAMES)
    limits = {j.get("name"): float(j.find("limit").get("upper")) for j in joints}
    for name, upper in limits.items():
        expected = math.pi / 2 if name.endswith("shoulder") else math.pi / 4
        assert upper == pytest.approx(expected, abs=1e-5)
        assert float(root.find(f"joint[@name='{name}']/limit").get("effort")) == pytest.approx(0.52)
    total = sum(float(m.get("value")) for m in root.iter("mass"))
    assert total == pytest.approx(QuteeGeometry().total_mass_kg) == pytest.approx(0.5)


def test_urdf_loads_in_pybullet_with_twelve_revolute_joints(world: QuteeSimulation) -> None:
    c = world.bullet
    infos = [c.getJointInfo(world.robot_id, i) for i in range(c.getNumJoints(world.robot_id))]
    revolute = [info for info in infos if info[2] == pybullet.JOINT_REVOLUTE]
    assert len(revolute) == 12
    for info in revolute:
        lower, upper = info[8], info[9]
        assert lower == pytest.approx(-upper)
        assert 0 < upper <= math.pi / 2 + 1e-6
    state = world.joint_state()
    assert np.all(np.abs(state.positions_rad) <= np.array(world.geometry.joint_limits_rad) + 1e-3)


def test_stands_at_the_neutral_height(world: QuteeSimulation) -> None:
    pose = world.base_pose()
    assert pose.position_m[2] == pytest.approx(world.geometry.standing_height_m, abs=0.005)
    assert world.tilt_rad() < 0.01
    np.testing.assert_allclose(world.joint_state().positions_rad, 0.0, atol=0.02)


def test_time_advances_only_by_stepping(world: QuteeSimulation) -> None:
    t = world.time_s
    world.base_pose()
    world.joint_state()
    assert world.time_s == t
    world.advance_to(t + 0.1)
    assert world.time_s == pytest.approx(t + 0.1)
    world.advance_to(t + 0.101)  # rounds up to the next physics step
    assert world.time_s == pytest.approx(t + 0.104)


def test_random_controllers_walk_and_spread(world: QuteeSimulation) -> None:
    rng = np.random.default_rng(0)
    descriptors = []
    for _ in range(20):
        start = world.base_pose().to_pose2d()
        end = run_controller(world, rng.random(24))[-1].to_pose2d()
        local = end.relative_to(start)
        descriptors.append((local.x_m, local.y_m))
        assert world.tilt_rad() < 1.0, "a random controller flipped the robot"
    d = np.array(descriptors)
    distances = np.hypot(d[:, 0], d[:, 1])
    assert np.count_nonzero(distances > 0.05) >= 5
    spread = d.max(axis=0) - d.min(axis=0)
    assert np.all(spread > 0.10), f"descriptors spread over only {spread} m"


def test_the_robot_is_never_reset(world: QuteeSimulation) -> None:
    rng = np.random.default_rng(3)
    end_first = run_controller(world, rng.random(24))[-1]
    assert world.base_pose().position_m == end_first.position_m
    second = run_controller(world, rng.random(24), seconds=0.02)
    assert np.linalg.norm(np.subtract(second[0].position_m, end_first.position_m)) < 0.02


def test_same_inputs_give_the_same_trajectory() -> None:
    genotype = np.random.default_rng(4).random(24)
    trajectories = []
    for _ in range(2):
        with QuteeSimulation(SIM) as w:
            w.advance_to(1.0)
            trajectories.append(
                [p.position_m + p.quaternion_xyzw for p in run_controller(w, genotype, 2.0)]
            )
    np.testing.assert_array_equal(trajectories[0], trajectories[1])


def test_start_pose_is_honoured() -> None:
    with QuteeSimulation(SIM, start=Pose2D(0.3, -0.2, 1.0)) as w:
        w.advance_to(0.5)
        pose = w.base_pose().to_pose2d()
    assert (pose.x_m, pose.y_m, pose.yaw_rad) == pytest.approx((0.3, -0.2, 1.0), abs=0.005)


def test_targets_beyond_the_limits_are_clamped_and_counted(world: QuteeSimulation) -> None:
    targets = np.zeros(12)
    targets[1] = 2.0  # elbow limit is pi/4
    targets[0] = -3.0  # shoulder limit is pi/2
    assert world.set_joint_targets(targets) == 2
    world.advance_to(world.time_s + 1.0)
    q = world.joint_state().positions_rad
    assert q[1] == pytest.approx(math.pi / 4, abs=0.03)
    assert q[0] == pytest.approx(-math.pi / 2, abs=0.05)


@pytest.mark.parametrize("bad", [np.zeros(11), np.full(12, np.nan)])
def test_bad_targets_are_refused(world: QuteeSimulation, bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="joint targets"):
        world.set_joint_targets(bad)


def test_torque_off_makes_the_robot_limp(world: QuteeSimulation) -> None:
    world.set_torque(False)
    world.set_joint_targets(np.full(12, 0.5))  # ignored without torque
    world.advance_to(world.time_s + 1.0)
    assert world.base_pose().position_m[2] < world.geometry.standing_height_m - 0.02
    world.set_torque(True)
    world.set_joint_targets(np.zeros(12))
    world.advance_to(world.time_s + 1.0)
    assert world.base_pose().position_m[2] == pytest.approx(
        world.geometry.standing_height_m, abs=0.01
    )


def test_fall_is_detected(world: QuteeSimulation) -> None:
    assert not world.is_fallen(1.0)
    world.bullet.resetBasePositionAndOrientation(
        world.robot_id, (0.0, 0.0, 0.2), world.bullet.getQuaternionFromEuler((math.pi, 0.0, 0.0))
    )
    world.advance_to(world.time_s + 1.0)
    assert world.is_fallen(1.0)
    assert world.tilt_rad() > 2.5


def test_driver_implements_the_robot_protocol(world: QuteeSimulation) -> None:
    robot = SimulatedQutee(world, RobotConfig(stand_s=0.5))
    assert isinstance(robot, RobotDriver)

    async def scenario() -> tuple[float, float]:
        await robot.send_joint_targets(np.full(12, 0.3))
        t0 = world.time_s
        await robot.stand()
        state = await robot.read_joint_state()
        return world.time_s - t0, float(np.abs(state.positions_rad).max())

    elapsed, deviation = run_simulated(scenario, world)
    assert elapsed == pytest.approx(0.5)
    assert deviation < 0.05
