"""Executing one controller: stream its joint targets at the control rate for one execution.

The executor streams targets on absolute deadlines of the loop clock (``LoopClock.ticks``),
reads the joints every tick, asks ``observe_body`` (the estimator, owned by the caller) for
the body's state, and returns the full state at every tick and at the end: the raw
material of the model's transitions. It never waits for anything but its own ticks.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from drivers.interface import JointState, RobotDriver
from rfqd_rt.config_runtime import WatchdogConfig
from rfqd_rt.controller import PeriodicGaitController, crouch_targets
from rfqd_rt.state import STATE_DIM, state_vector
from scheduler.runtime.clock import LoopClock

__all__ = [
    "BodyObserver",
    "BodyState",
    "ExecutionTrace",
    "TickObserver",
    "execute_controller",
    "full_state",
]


class BodyObserver(Protocol):
    """The body part of the state at the current time (the estimator's estimate)."""

    def __call__(self) -> BodyState: ...


class BodyState(Protocol):
    position_m: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]  # roll, pitch, yaw
    linear_velocity_m_s: tuple[float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]


def full_state(body: BodyState, joints: JointState) -> np.ndarray:
    """The 37-number state from the body estimate and the joints."""
    roll, pitch, yaw = body.attitude_rad
    return state_vector(
        position_m=np.asarray(body.position_m), yaw_rad=yaw, roll_rad=roll, pitch_rad=pitch,
        linear_velocity_m_s=np.asarray(body.linear_velocity_m_s),
        angular_velocity_rad_s=np.asarray(body.angular_velocity_rad_s),
        joint_positions_rad=joints.positions_rad, joint_velocities_rad_s=joints.velocities_rad_s,
    )  # fmt: skip


class TickObserver(Protocol):
    def __call__(self, time_s: float, joints: JointState, targets_rad: np.ndarray) -> None: ...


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
    states: np.ndarray  # (ticks + 1, 37): at every tick, then at the end
    missed_ticks: int
    max_lateness_s: float


async def execute_controller(
    robot: RobotDriver,
    controller: PeriodicGaitController,
    clock: LoopClock,
    *,
    control_hz: float,
    duration_s: float,
    observe_body: BodyObserver | None = None,
    stop: asyncio.Event | None = None,
    on_tick: TickObserver | None = None,
) -> ExecutionTrace:
    """Run ``controller`` for ``duration_s`` seconds, or until ``stop`` is set: the loop
    wakes when it is, between two ticks, so the caller's reaction (the crouch after a
    tipping stop) is not held back for up to a control period. Waiting for the next tick
    crouched a fast tipper 8 ms after the watchdog's call, 0.07 rad further over
    (``bench/diagnostics/tip_reaction.py``).

    The targets ramp in from the joint angles read at the first tick over
    ``controller.config.ramp_s`` (:meth:`PeriodicGaitController.starting_from`), so an
    execution never jumps the servos to its first targets. Without ``observe_body`` the
    trace holds no states (``states`` has no rows).
    ``on_tick(time_s, joints, targets_rad)`` sees every tick (the bus's /joints, /command).
    """
    period = 1.0 / control_hz
    n_ticks = round(duration_s * control_hz)
    start = clock.now_s()
    times, targets, positions, velocities, states = [], [], [], [], []
    missed = 0
    max_late = 0.0
    completed = True
    async for tick in clock.ticks(period, start_s=start, until=stop):
        if tick.index >= n_ticks:
            break
        if stop is not None and stop.is_set():
            completed = False
            break
        missed += tick.missed
        max_late = max(max_late, tick.lateness_s)
        joints = await robot.read_joint_state()
        if observe_body is not None:
            states.append(full_state(observe_body(), joints))
        if not times:  # the first tick: ramp in from where the joints are (controller.ramp_s)
            controller = controller.starting_from(joints.positions_rad)
        target = controller.targets_at(tick.deadline_s - start)
        await robot.send_joint_targets(target)
        if on_tick is not None:
            on_tick(tick.deadline_s, joints, target)
        times.append(tick.deadline_s)
        targets.append(target)
        positions.append(joints.positions_rad)
        velocities.append(joints.velocities_rad_s)
    else:  # the ticks ended without a break: ``stop`` was set between two of them
        completed = False
    if observe_body is not None:
        states.append(full_state(observe_body(), await robot.read_joint_state()))
    shape = (0, len(robot.joint_limits_rad))
    return ExecutionTrace(
        start_s=start,
        end_s=clock.now_s(),
        completed=completed,
        tick_times_s=np.asarray(times),
        targets_rad=np.asarray(targets).reshape(-1, shape[1]),
        joint_positions_rad=np.asarray(positions).reshape(-1, shape[1]),
        joint_velocities_rad_s=np.asarray(velocities).reshape(-1, shape[1]),
        states=np.asarray(states).reshape(-1, STATE_DIM),
        missed_ticks=missed,
        max_lateness_s=max_late,
    )


async def hold_crouch(robot: RobotDriver, clock: LoopClock, watchdog: WatchdogConfig) -> None:
    """After a tipping stop: hold the crouch (``watchdog.tip_crouch_elbow_rad``) for
    ``watchdog.tip_crouch_s`` (nothing when 0); the caller stands the robot after it.

    Standing at once is what a tipping body is least able to take: it raises the centre of
    mass while the body still turns (bench/diagnostics/tip_reaction.py: the controller a 2-hour
    run fell from, 0.2 s after its tipping stop, peaks at 0.76 rad with a 0.5 s crouch).
    """
    if watchdog.tip_crouch_s > 0:
        await robot.send_joint_targets(crouch_targets(watchdog.tip_crouch_elbow_rad))
        await clock.sleep_until(clock.now_s() + watchdog.tip_crouch_s)
