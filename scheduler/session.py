"""A learning session: stand, then execute controllers back to back, reset-free.

:func:`run_session` owns two tasks in one task group: the pose tracker (mocap frames into
the Kalman estimator) and the episode loop. The loop follows the paper's *sequential*
schedule: before each evaluation it retrains the model when due and runs a few slices of
QD in imagination, then asks the algorithm for a plan, executes it, measures the outcome
and tells the algorithm. (The runtime issue moves training and imagination off the control
path.) Every execution's transitions go to the replay buffer.

It stops on the first of: the evaluation budget, the time budget, a fall, or the robot
leaving the recovery zone. Poses are in the *run frame*: the robot's pose when the session
started is the origin, heading along +x.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.interface import MocapSource, RobotDriver
from replay.buffer import TransitionBuffer
from rfqd_rt.algorithm import RFQD, Context, Outcome, Plan, TellReport
from rfqd_rt.archive import AddResult, ArchiveMetrics
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import PeriodicGaitController
from rfqd_rt.model import TrainReport, execution_transitions
from rfqd_rt.pose import Pose2D, wrap_angle
from rfqd_rt.recovery import Mode
from rfqd_rt.task import arc_fitness, descriptor
from scheduler.clock import LoopClock
from scheduler.estimator import KalmanPoseEstimator, PoseEstimate
from scheduler.execution import ExecutionTrace, execute_controller, full_state
from scheduler.taskgroup import owned_tasks

__all__ = [
    "EpisodeReport",
    "NoMocapError",
    "RunFrame",
    "SessionSummary",
    "StopReason",
    "run_session",
]


class NoMocapError(RuntimeError):
    """The mocap stream gave no usable frame: the robot's pose is unknown."""


class StopReason:
    EVALUATIONS = "evaluation budget reached"
    DURATION = "time budget reached"
    FALL = "the robot fell"
    LEFT_RECOVERY_ZONE = "the robot left the recovery zone"


@dataclass(frozen=True, slots=True)
class EpisodeReport:
    """One execution: plan, poses in the run frame, measurements and the archive's verdict."""

    index: int
    plan: Plan
    start: Pose2D
    end: Pose2D
    descriptor: np.ndarray
    fitness: float
    trace: ExecutionTrace
    told: TellReport
    metrics: ArchiveMetrics
    model_version: int

    @property
    def genotype(self) -> np.ndarray:
        return self.plan.genotype

    @property
    def verdict(self) -> AddResult:
        return self.told.verdict

    @property
    def mode(self) -> Mode:
        return self.plan.mode

    @property
    def distance_from_centre_m(self) -> float:
        return self.end.distance_from_origin_m()


@dataclass(frozen=True, slots=True)
class SessionSummary:
    evaluations: int
    stop_reason: str
    simulated_s: float
    final_pose: Pose2D
    metrics: ArchiveMetrics
    mode_counts: dict[Mode, int]
    imagined_evaluations: int
    model_version: int


@dataclass(frozen=True, slots=True)
class _RunFrameBody:
    position_m: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]
    linear_velocity_m_s: tuple[float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]


class RunFrame:
    """The frame of the robot's pose at the start of the run (origin, heading +x)."""

    def __init__(self, centre: PoseEstimate) -> None:
        self.origin = centre.pose2d()
        self._c, self._s = math.cos(self.origin.yaw_rad), math.sin(self.origin.yaw_rad)

    def _rotate(self, x: float, y: float) -> tuple[float, float]:
        return self._c * x + self._s * y, -self._s * x + self._c * y

    def pose(self, estimate: PoseEstimate) -> Pose2D:
        return estimate.pose2d().relative_to(self.origin)

    def body(self, estimate: PoseEstimate) -> _RunFrameBody:
        x, y, z = estimate.position_m
        rx, ry = self._rotate(x - self.origin.x_m, y - self.origin.y_m)
        vx, vy, vz = estimate.linear_velocity_m_s
        rvx, rvy = self._rotate(vx, vy)
        roll, pitch, yaw = estimate.attitude_rad
        return _RunFrameBody(
            position_m=(rx, ry, z),  # heights stay absolute: the floor is the floor
            attitude_rad=(roll, pitch, float(wrap_angle(yaw - self.origin.yaw_rad))),
            linear_velocity_m_s=(rvx, rvy, vz),
            angular_velocity_rad_s=estimate.angular_velocity_rad_s,
        )


# How long to wait for the first mocap frame before declaring the stream dead (s).
_FIRST_FRAME_TIMEOUT_S = 2.0


async def _track_pose(mocap: MocapSource, estimator: KalmanPoseEstimator) -> None:
    async for frame in mocap.frames():
        estimator.update(frame)


async def _first_estimate(estimator: KalmanPoseEstimator, clock: LoopClock, rate_hz: float) -> None:
    try:
        async with asyncio.timeout(_FIRST_FRAME_TIMEOUT_S):
            while not estimator.initialised:
                await clock.sleep_until(clock.now_s() + 1.0 / rate_hz)
    except TimeoutError:
        raise NoMocapError(
            f"no motion-capture frame within {_FIRST_FRAME_TIMEOUT_S} s of standing: "
            "is the mocap stream running and tracking the robot?"
        ) from None


async def run_session(
    *,
    config: ExperimentConfig,
    robot: RobotDriver,
    mocap: MocapSource,
    algorithm: RFQD,
    buffer: TransitionBuffer | None = None,
    on_episode: Callable[[EpisodeReport], None] = lambda report: None,
    on_train: Callable[[TrainReport], None] = lambda report: None,
) -> SessionSummary:
    """Run ``algorithm`` on the robot until a stop condition (module docstring)."""
    clock = LoopClock()
    estimator = KalmanPoseEstimator(config.estimator, config.mocap)
    buffer = buffer if buffer is not None else TransitionBuffer(config.model.buffer_capacity)
    budget = config.run.evaluations or math.inf
    t_begin = clock.now_s()
    deadline = t_begin + config.run.duration_s if config.run.duration_s > 0 else math.inf
    imagination_batches = config.imagination.batches_per_evaluation
    async with owned_tasks() as tasks:
        tracker = tasks.create_task(_track_pose(mocap, estimator), name="pose-tracker")
        try:
            await robot.set_torque(True)
            await robot.stand()
            await _first_estimate(estimator, clock, config.mocap.rate_hz)
            frame = RunFrame(estimator.estimate(clock.now_s()))

            def observe_body() -> _RunFrameBody:
                return frame.body(estimator.estimate(clock.now_s()))

            async def current_context() -> Context:
                joints = await robot.read_joint_state()
                return Context(
                    pose=frame.pose(estimator.estimate(clock.now_s())),
                    state=full_state(observe_body(), joints),
                )

            index = 0
            reason = StopReason.EVALUATIONS
            while True:
                if index >= budget:
                    reason = StopReason.EVALUATIONS
                    break
                if clock.now_s() >= deadline:
                    reason = StopReason.DURATION
                    break
                context = await current_context()
                if algorithm.training_due() and len(buffer) >= 2:
                    on_train(algorithm.train(buffer.transitions(), context.state))
                algorithm.imagine(imagination_batches)
                plan = algorithm.ask(context)
                if plan.mode is Mode.STOP:
                    reason = StopReason.LEFT_RECOVERY_ZONE
                    break
                start = context.pose
                trace = await execute_controller(
                    robot,
                    PeriodicGaitController(plan.genotype, config.controller),
                    clock,
                    control_hz=config.robot.control_hz,
                    duration_s=config.controller.execution_s,
                    observe_body=observe_body,
                )
                state = estimator.estimate(clock.now_s())
                end = frame.pose(state)
                bd = descriptor(start, end)
                turn = end.relative_to(start).yaw_rad
                fitness = arc_fitness(float(bd[0]), float(bd[1]), turn)
                buffer.add(
                    execution_transitions(
                        trace.states, plan.genotype, config.controller,
                        control_hz=config.robot.control_hz, step_hz=config.model.step_hz,
                    ),
                    execution=index,
                )  # fmt: skip
                outcome = Outcome(fitness=fitness, descriptor=bd, heading_change_rad=turn)
                told = algorithm.tell(plan, outcome)
                on_episode(
                    EpisodeReport(
                        index=index, plan=plan, start=start, end=end, descriptor=bd,
                        fitness=fitness, trace=trace, told=told, metrics=algorithm.metrics(),
                        model_version=algorithm.model.version if algorithm.model else 0,
                    )
                )  # fmt: skip
                index += 1
                if state.tilt_rad > config.robot.fall_tilt_rad:
                    reason = StopReason.FALL
                    break
                if end.distance_from_origin_m() > config.zones.recovery_radius_m:
                    reason = StopReason.LEFT_RECOVERY_ZONE
                    break
            await robot.stand()
            final = frame.pose(estimator.estimate(clock.now_s()))
        finally:
            tracker.cancel()
    return SessionSummary(
        evaluations=index,
        stop_reason=reason,
        simulated_s=clock.now_s() - t_begin,
        final_pose=final,
        metrics=algorithm.metrics(),
        mode_counts=dict(algorithm.mode_counts),
        imagined_evaluations=(
            algorithm.imagination.imagined_evaluations if algorithm.imagination else 0
        ),
        model_version=algorithm.model.version if algorithm.model else 0,
    )
