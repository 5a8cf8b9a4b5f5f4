"""Executing one controller: stream its joint targets at the control rate for one execution.

The executor streams targets on absolute deadlines of the loop clock (``LoopClock.ticks``),
reads the joints every tick, and returns what happened; it measures nothing about the body
(that is the estimator's job) and never waits for anything but its own ticks.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np

from drivers.interface import RobotDriver
from rfqd_rt.controller import PeriodicGaitController
from scheduler.clock import LoopClock

__all__ = ["ExecutionTrace", "execute_controller"]


@dataclass(frozen=True, slots=True)
class ExecutionTrace:
    """Timings and joint data of one execution; arrays have one row per control tick."""

    start_s: float
    end_s: float
    completed: bool  # False when stopped early (preempted)
    tick_times_s: np.ndarray
    targets_rad: np.ndarray
    joint_positions_rad: np.ndarray
    joint_velocities_rad_s: np.ndarray
    missed_ticks: int
    max_lateness_s: float


async def execute_controller(
    robot: RobotDriver,
    controller: PeriodicGaitController,
    clock: LoopClock,
    *,
    control_hz: float,
    duration_s: float,
    stop: asyncio.Event | None = None,
) -> ExecutionTrace:
    """Run ``controller`` for ``duration_s`` seconds, or until ``stop`` is set."""
    period = 1.0 / control_hz
    n_ticks = round(duration_s * control_hz)
    start = clock.now_s()
    times, targets, positions, velocities = [], [], [], []
    missed = 0
    max_late = 0.0
    completed = True
    async for tick in clock.ticks(period, start_s=start):
        if tick.index >= n_ticks:
            break
        if stop is not None and stop.is_set():
            completed = False
            break
        missed += tick.missed
        max_late = max(max_late, tick.lateness_s)
        target = controller.targets_at(tick.deadline_s - start)
        await robot.send_joint_targets(target)
        joints = await robot.read_joint_state()
        times.append(tick.deadline_s)
        targets.append(target)
        positions.append(joints.positions_rad)
        velocities.append(joints.velocities_rad_s)
    shape = (0, len(robot.joint_limits_rad))
    return ExecutionTrace(
        start_s=start,
        end_s=clock.now_s(),
        completed=completed,
        tick_times_s=np.asarray(times),
        targets_rad=np.asarray(targets).reshape(-1, shape[1]),
        joint_positions_rad=np.asarray(positions).reshape(-1, shape[1]),
        joint_velocities_rad_s=np.asarray(velocities).reshape(-1, shape[1]),
        missed_ticks=missed,
        max_lateness_s=max_late,
    )
