"""The simulated Qutee: a pybullet world (DIRECT mode, no GUI) and its async robot driver.

:class:`QuteeSimulation` is the synchronous world. Its time advances only in :meth:`step`
(and :meth:`advance_to`), which the simulated-time event loop of ``scheduler.runtime.clock`` calls
when every task is waiting; nothing here sleeps. The robot is never reset: it stays where
the last controller left it, for the whole life of the world.

:class:`SimulatedQutee` wraps the world in the :class:`drivers.interface.RobotDriver`
protocol, the same one the Dynamixel driver implements.
"""

from __future__ import annotations

import asyncio
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.quiet import c_output_silenced

with c_output_silenced():  # pybullet prints its build time when imported
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

from drivers.interface import JointState
from drivers.qutee_urdf import FOOT_LINK_NAMES, QuteeGeometry, qutee_urdf
from rfqd_rt.config import RobotConfig, SimConfig
from rfqd_rt.controller import JOINT_NAMES, N_JOINTS
from rfqd_rt.maze import Box
from rfqd_rt.pose import Pose2D, tilt_from_quaternion, yaw_from_quaternion

__all__ = ["BasePose", "QuteeSimulation", "SimulatedQutee"]

# Room above the floor when the robot is placed, so it starts in the air and settles.
_DROP_HEIGHT_M = 0.005


@dataclass(frozen=True, slots=True)
class BasePose:
    """Ground-truth pose of the body in the world (simulation only)."""

    time_s: float
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]

    def to_pose2d(self) -> Pose2D:
        return Pose2D(
            self.position_m[0], self.position_m[1], yaw_from_quaternion(self.quaternion_xyzw)
        )


def _joint_set(joints: Sequence[int]) -> set[int]:
    """``joints`` as a set of indices in JOINT_NAMES order, each checked."""
    for j in joints:
        if not 0 <= j < N_JOINTS:
            raise ValueError(f"joint {j}: must be 0-{N_JOINTS - 1}")
    return set(joints)


class QuteeSimulation:
    """The Qutee on a flat floor; simulated time is ``steps / physics_hz``."""

    def __init__(
        self,
        sim: SimConfig,
        *,
        geometry: QuteeGeometry | None = None,
        start: Pose2D = Pose2D(0.0, 0.0, 0.0),
        walls: Sequence[Box] = (),
        wall_height_m: float = 0.1,
    ) -> None:
        self.config = sim
        self.geometry = geometry or QuteeGeometry(
            servo_torque_nm=sim.servo_max_torque_nm, servo_speed_rad_s=sim.servo_max_speed_rad_s
        )
        self._dt_s = 1.0 / sim.physics_hz
        self._steps = 0
        with c_output_silenced():  # and "argv[0]=" on connecting
            self._client = BulletClient(connection_mode=pybullet.DIRECT)
        self._disabled: set[int] = set()  # joints without motor force (a limp leg)
        self._locked: set[int] = set()  # joints held at their stand angle (a stuck leg)
        try:
            self._build(start)
            self.wall_ids = [self._add_wall(w, wall_height_m) for w in walls]
        except BaseException:
            self._client.disconnect()
            raise
        self._limits = np.array(self.geometry.joint_limits_rad)
        self._commanded = np.zeros(N_JOINTS)  # the last targets, after clamping (rad)
        self._torque_on = False
        self.set_torque(True)
        self.set_joint_targets(np.zeros(N_JOINTS))

    def _build(self, start: Pose2D) -> None:
        c = self._client
        c.setGravity(0.0, 0.0, -9.81)
        c.setTimeStep(self._dt_s)
        c.setPhysicsEngineParameter(numSolverIterations=self.config.solver_iterations)
        plane_shape = c.createCollisionShape(pybullet.GEOM_PLANE)
        self.floor_id = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=plane_shape)
        # Bullet multiplies the two bodies' coefficients: the floor's 1 makes the feet's value
        # the effective one.
        c.changeDynamics(self.floor_id, -1, lateralFriction=1.0)
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="qutee-")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(qutee_urdf(self.geometry))
            self.robot_id = c.loadURDF(
                path,
                basePosition=(
                    start.x_m,
                    start.y_m,
                    self.geometry.standing_height_m + _DROP_HEIGHT_M,
                ),
                baseOrientation=c.getQuaternionFromEuler((0.0, 0.0, start.yaw_rad)),
                flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
            )
        finally:
            os.unlink(path)
        by_name: dict[str, int] = {}
        links: dict[str, int] = {}
        for index in range(c.getNumJoints(self.robot_id)):
            info = c.getJointInfo(self.robot_id, index)
            by_name[info[1].decode()] = index
            links[info[12].decode()] = index
        self.joint_indices = [by_name[name] for name in JOINT_NAMES]
        self.foot_links = [links[name] for name in FOOT_LINK_NAMES]
        for link in self.foot_links:
            c.changeDynamics(self.robot_id, link, lateralFriction=self.config.foot_friction)
        # The servo speed limit is the motor's (setJointMotorControl2's maxVelocity), never
        # changeDynamics(maxJointVelocity): that clamps the joint state and injects energy
        # (the robot was seen jumping metres high).

    def _add_wall(self, box: Box, height_m: float) -> int:
        """A static box on the floor (a maze wall)."""
        c = self._client
        half = ((box.x_max - box.x_min) / 2, (box.y_max - box.y_min) / 2, height_m / 2)
        shape = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        centre = ((box.x_min + box.x_max) / 2, (box.y_min + box.y_max) / 2, height_m / 2)
        return c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, basePosition=centre)

    def touching_walls(self) -> bool:
        """True if any part of the robot is in contact with a wall now."""
        return any(
            self._client.getContactPoints(bodyA=self.robot_id, bodyB=wall) for wall in self.wall_ids
        )

    def wall_contact_normals(self) -> list[tuple[float, float]]:
        """The horizontal directions, world frame, from the robot into each wall it touches
        now: one unit vector (x, y) per contact point; empty when it touches none.

        pybullet's ``contactNormalOnB`` points from the wall (B) towards the robot (A); a
        contact on a wall's top (a leg resting on it) has no horizontal part and is left out.
        """
        normals = []
        for wall in self.wall_ids:
            for contact in self._client.getContactPoints(bodyA=self.robot_id, bodyB=wall):
                nx, ny = -contact[7][0], -contact[7][1]
                length = math.hypot(nx, ny)
                if length > 0.5:  # mostly horizontal: a side of the wall
                    normals.append((nx / length, ny / length))
        return normals

    def disable_joints(self, joints: Sequence[int]) -> None:
        """Take the motor force off ``joints`` (indices in JOINT_NAMES order) for good."""
        self._disabled |= _joint_set(joints)
        self._client.setJointMotorControlArray(
            self.robot_id, [self.joint_indices[j] for j in joints], pybullet.VELOCITY_CONTROL,
            targetVelocities=[0.0] * len(joints), forces=[0.0] * len(joints),
        )  # fmt: skip

    def lock_joints(self, joints: Sequence[int]) -> None:
        """Hold ``joints`` (indices in JOINT_NAMES order) at their stand angle (0 rad) for good,
        whatever they are commanded: a stuck leg. The servos keep their force, as a Dynamixel
        that no longer receives commands (a cut cable on its leg's chain) holds its last goal.
        """
        self._locked |= _joint_set(joints)
        if self._torque_on:
            self.set_joint_targets(self._commanded)

    # -- time ---------------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated time since the world was built (s)."""
        return self._steps * self._dt_s

    @property
    def physics_dt_s(self) -> float:
        return self._dt_s

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``1 / physics_hz``."""
        for _ in range(n):
            self._client.stepSimulation()
        self._steps += n

    def advance_to(self, t_s: float) -> None:
        """Step until simulated time reaches ``t_s`` (to the next physics step at or past it)."""
        # The tolerance (a billionth of a step) must stay below the event loop's clock
        # resolution (1 ns), or a timer a hair past a step would never fire.
        needed = math.ceil((t_s - self.time_s) / self._dt_s - 1e-9)
        if needed > 0:
            self.step(needed)

    # -- robot --------------------------------------------------------------------------------

    def set_torque(self, enabled: bool) -> None:
        """Stiff servos tracking their targets, or limp joints (no motor force)."""
        self._torque_on = enabled
        if not enabled:
            self._client.setJointMotorControlArray(
                self.robot_id,
                self.joint_indices,
                pybullet.VELOCITY_CONTROL,
                targetVelocities=[0.0] * N_JOINTS,
                forces=[0.0] * N_JOINTS,
            )

    def set_joint_targets(self, targets_rad: np.ndarray) -> int:
        """Command joint angles, clamped to the limits; returns how many were clamped."""
        targets = np.asarray(targets_rad, dtype=np.float64)
        if targets.shape != (N_JOINTS,) or not np.all(np.isfinite(targets)):
            raise ValueError(
                f"joint targets: shape {targets.shape}, must be ({N_JOINTS},) and finite"
            )
        clamped = np.clip(targets, -self._limits, self._limits)
        self._commanded = clamped
        held = clamped.copy()
        held[list(self._locked)] = 0.0
        if self._torque_on:
            # setJointMotorControlArray has no maxVelocity, hence one call per joint.
            for k, (joint, target) in enumerate(
                zip(self.joint_indices, held.tolist(), strict=True)
            ):
                if k in self._disabled:
                    continue
                self._client.setJointMotorControl2(
                    self.robot_id,
                    joint,
                    pybullet.POSITION_CONTROL,
                    targetPosition=target,
                    force=self.geometry.servo_torque_nm,
                    positionGain=self.config.servo_position_gain,
                    velocityGain=self.config.servo_velocity_gain,
                    maxVelocity=self.geometry.servo_speed_rad_s,
                )
        return int(np.count_nonzero(clamped != targets))

    def joint_state(self) -> JointState:
        states = self._client.getJointStates(self.robot_id, self.joint_indices)
        return JointState(
            stamp_s=self.time_s,
            positions_rad=np.array([s[0] for s in states]),
            velocities_rad_s=np.array([s[1] for s in states]),
        )

    def base_pose(self) -> BasePose:
        position, quaternion = self._client.getBasePositionAndOrientation(self.robot_id)
        return BasePose(self.time_s, tuple(position), tuple(quaternion))

    def base_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m/s) and angular (rad/s) velocity of the body in the world frame."""
        linear, angular = self._client.getBaseVelocity(self.robot_id)
        return np.array(linear), np.array(angular)

    def tilt_rad(self) -> float:
        return tilt_from_quaternion(self.base_pose().quaternion_xyzw)

    def is_fallen(self, fall_tilt_rad: float) -> bool:
        """True when the body is tilted from upright by more than ``fall_tilt_rad``."""
        return self.tilt_rad() > fall_tilt_rad

    def apply_body_push(self, force_n: tuple[float, float, float]) -> None:
        """Apply an external force at the body centre for the next step (tests, disturbances)."""
        position = self.base_pose().position_m
        self._client.applyExternalForce(self.robot_id, -1, force_n, position, pybullet.WORLD_FRAME)

    @property
    def bullet(self) -> BulletClient:
        """The pybullet client, for quaternion helpers of the simulated mocap."""
        return self._client

    def close(self) -> None:
        if self._client is not None:
            self._client.disconnect()
            self._client = None

    def __enter__(self) -> QuteeSimulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimulatedQutee:
    """The :class:`~drivers.interface.RobotDriver` of the simulated robot."""

    def __init__(self, world: QuteeSimulation, robot: RobotConfig) -> None:
        self.world = world
        self.robot_config = robot
        self.joint_limits_rad = world.geometry.joint_limits_rad
        self.clamped_targets = 0

    async def set_torque(self, enabled: bool) -> None:
        self.world.set_torque(enabled)

    async def send_joint_targets(self, targets_rad: np.ndarray) -> None:
        self.clamped_targets += self.world.set_joint_targets(targets_rad)

    async def read_joint_state(self) -> JointState:
        return self.world.joint_state()

    async def stand(self) -> None:
        self.world.set_torque(True)
        self.world.set_joint_targets(np.zeros(N_JOINTS))
        await asyncio.sleep(self.robot_config.stand_s)
