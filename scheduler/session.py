"""A learning session: stand, then execute controllers back to back, reset-free.

:func:`run_session` owns two tasks in one task group: the pose tracker (mocap frames into
the Kalman estimator) and the episode loop (ask the algorithm, execute, measure, tell). It
stops on the first of: the evaluation budget, the time budget, a fall, or the robot leaving
the recovery zone. The centre of the zones is where the robot stood when the session
started.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from drivers.interface import MocapSource, RobotDriver
from rfqd_rt.archive import AddResult, ArchiveMetrics
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import PeriodicGaitController
from rfqd_rt.pose import Pose2D
from rfqd_rt.task import arc_fitness, descriptor
from scheduler.clock import LoopClock
from scheduler.estimator import KalmanPoseEstimator
from scheduler.execution import ExecutionTrace, execute_controller
from scheduler.taskgroup import owned_tasks

__all__ = [
    "AskTell",
    "EpisodeReport",
    "NoMocapError",
    "SessionSummary",
    "StopReason",
    "run_session",
]


class AskTell(Protocol):
    """What a session needs of a QD loop (``rfqd_rt.qd``)."""

    def ask(self) -> np.ndarray: ...

    def tell(self, genotype: np.ndarray, fitness: float, descriptor: np.ndarray) -> AddResult: ...

    def metrics(self) -> ArchiveMetrics: ...


class NoMocapError(RuntimeError):
    """The mocap stream gave no usable frame: the robot's pose is unknown."""


class StopReason:
    EVALUATIONS = "evaluation budget reached"
    DURATION = "time budget reached"
    FALL = "the robot fell"
    LEFT_RECOVERY_ZONE = "the robot left the recovery zone"


@dataclass(frozen=True, slots=True)
class EpisodeReport:
    """One execution: poses relative to the session's centre, descriptor and fitness."""

    index: int
    genotype: np.ndarray
    start: Pose2D
    end: Pose2D
    descriptor: np.ndarray
    fitness: float
    trace: ExecutionTrace
    verdict: AddResult
    metrics: ArchiveMetrics

    @property
    def distance_from_centre_m(self) -> float:
        return self.end.distance_from_origin_m()


@dataclass(frozen=True, slots=True)
class SessionSummary:
    evaluations: int
    stop_reason: str
    simulated_s: float
    final_pose: Pose2D


# How long to wait for the first mocap frame before declaring the stream dead (s).
_FIRST_FRAME_TIMEOUT_S = 2.0


async def _track_pose(mocap: MocapSource, estimator: KalmanPoseEstimator) -> None:
    async for frame in mocap.frames():
        estimator.update(frame)


async def run_session(
    *,
    config: ExperimentConfig,
    robot: RobotDriver,
    mocap: MocapSource,
    algorithm: AskTell,
    on_episode: Callable[[EpisodeReport], None] = lambda report: None,
) -> SessionSummary:
    """Execute ``algorithm``'s controllers until a stop condition; see the module docstring."""
    clock = LoopClock()
    estimator = KalmanPoseEstimator(config.estimator, config.mocap)
    budget = config.run.evaluations or math.inf
    t_begin = clock.now_s()
    deadline = t_begin + config.run.duration_s if config.run.duration_s > 0 else math.inf
    async with owned_tasks() as tasks:
        tracker = tasks.create_task(_track_pose(mocap, estimator), name="pose-tracker")
        try:
            await robot.set_torque(True)
            await robot.stand()
            try:
                async with asyncio.timeout(_FIRST_FRAME_TIMEOUT_S):
                    while not estimator.initialised:
                        await clock.sleep_until(clock.now_s() + 1.0 / config.mocap.rate_hz)
            except TimeoutError:
                raise NoMocapError(
                    f"no motion-capture frame within {_FIRST_FRAME_TIMEOUT_S} s of standing: "
                    "is the mocap stream running and tracking the robot?"
                ) from None
            centre = estimator.estimate(clock.now_s()).pose2d()
            index = 0
            reason = StopReason.EVALUATIONS
            while True:
                if index >= budget:
                    reason = StopReason.EVALUATIONS
                    break
                if clock.now_s() >= deadline:
                    reason = StopReason.DURATION
                    break
                genotype = algorithm.ask()
                controller = PeriodicGaitController(genotype, config.controller)
                start = estimator.estimate(clock.now_s()).pose2d().relative_to(centre)
                trace = await execute_controller(
                    robot,
                    controller,
                    clock,
                    control_hz=config.robot.control_hz,
                    duration_s=config.controller.execution_s,
                )
                state = estimator.estimate(clock.now_s())
                end = state.pose2d().relative_to(centre)
                bd = descriptor(start, end)
                heading_change = end.relative_to(start).yaw_rad
                fitness = arc_fitness(float(bd[0]), float(bd[1]), heading_change)
                verdict = algorithm.tell(genotype, fitness, bd)
                on_episode(
                    EpisodeReport(
                        index,
                        genotype,
                        start,
                        end,
                        bd,
                        fitness,
                        trace,
                        verdict,
                        algorithm.metrics(),
                    )
                )
                index += 1
                if state.tilt_rad > config.robot.fall_tilt_rad:
                    reason = StopReason.FALL
                    break
                if end.distance_from_origin_m() > config.zones.recovery_radius_m:
                    reason = StopReason.LEFT_RECOVERY_ZONE
                    break
            await robot.stand()
            final = estimator.estimate(clock.now_s()).pose2d().relative_to(centre)
        finally:
            tracker.cancel()
    return SessionSummary(
        evaluations=index, stop_reason=reason, simulated_s=clock.now_s() - t_begin, final_pose=final
    )
