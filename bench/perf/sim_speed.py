"""Simulated seconds per wall second of one 5 s execution on the simulated Qutee.

Measures the full stack of an execution: the simulated-time event loop, the executor
streaming joint targets at 50 Hz, the simulated mocap at 100 Hz and the Kalman estimator
consuming it, concurrently, exactly as `rfqd-rt run` runs them. Also the physics alone
(the same controller stepped in a plain loop), to show what the runtime costs on top.

Target (issue 2): at least 20x real time on this machine (2 cores). Prints the median of 5.

    python -m bench.perf.sim_speed [--repeats 5]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import time

import numpy as np

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import PeriodicGaitController
from scheduler.estimator import KalmanPoseEstimator
from scheduler.execution import execute_controller
from scheduler.runtime.clock import LoopClock, run_simulated
from scheduler.runtime.taskgroup import owned_tasks


def one_execution_with_mocap(config: ExperimentConfig, seed: int) -> float:
    """Wall seconds of one execution (after standing), with mocap and estimator running."""
    rng = np.random.default_rng(seed)
    with QuteeSimulation(config.sim) as world:
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng)
        estimator = KalmanPoseEstimator(config.estimator, config.mocap)
        controller = PeriodicGaitController(rng.random(24), config.controller)

        async def track() -> None:
            async for frame in mocap.frames():
                estimator.update(frame)

        async def main() -> float:
            async with owned_tasks() as tasks:
                tracker = tasks.create_task(track())
                await robot.stand()
                wall = time.perf_counter()
                await execute_controller(
                    robot, controller, LoopClock(), control_hz=config.robot.control_hz,
                    duration_s=config.controller.execution_s,
                )  # fmt: skip
                wall = time.perf_counter() - wall
                tracker.cancel()
            assert estimator.accepted > 400
            return wall

        return run_simulated(main, world)


def physics_only(config: ExperimentConfig, seed: int) -> float:
    rng = np.random.default_rng(seed)
    with QuteeSimulation(config.sim) as world:
        world.advance_to(1.0)
        controller = PeriodicGaitController(rng.random(24), config.controller)
        dt = 1.0 / config.robot.control_hz
        t0 = world.time_s
        wall = time.perf_counter()
        for i in range(round(config.controller.execution_s / dt)):
            world.set_joint_targets(controller.targets_at(i * dt))
            world.advance_to(t0 + (i + 1) * dt)
        return time.perf_counter() - wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    config = ExperimentConfig()
    sim_s = config.controller.execution_s
    full = [sim_s / one_execution_with_mocap(config, seed) for seed in range(args.repeats)]
    bare = [sim_s / physics_only(config, seed) for seed in range(args.repeats)]
    print(
        f"5 s execution, physics {config.sim.physics_hz:.0f} Hz, control "
        f"{config.robot.control_hz:.0f} Hz, mocap {config.mocap.rate_hz:.0f} Hz, "
        f"{args.repeats} runs"
    )
    for label, ratios in (("full stack (loop, executor, mocap, estimator)", full),
                          ("physics alone", bare)):  # fmt: skip
        runs = ", ".join(f"{x:.1f}" for x in ratios)
        print(f"  {label:46s} median {statistics.median(ratios):5.1f}x real time  (runs: {runs})")
    print(f"  target: >= 20x  ->  {'met' if statistics.median(full) >= 20 else 'NOT met'}")


if __name__ == "__main__":
    asyncio.run(asyncio.sleep(0))  # warm the asyncio import outside the timing
    main()
