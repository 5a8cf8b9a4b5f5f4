"""A session on the simulated Qutee: the pybullet world, its driver and mocap, and the
simulated-time event loop (``run.speed``); the rest is :mod:`scheduler.session_wiring`."""

from __future__ import annotations

from typing import Any

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.pose import Pose2D
from rfqd_rt.seeding import rng_for
from scheduler.episode import SessionSummary
from scheduler.runtime.clock import run_simulated
from scheduler.session_wiring import SessionOptions, make_algorithm, session_main

__all__ = ["make_algorithm", "run_simulated_session", "simulate"]


def simulate(config: ExperimentConfig, options: SessionOptions) -> SessionSummary:
    """Run one session of ``config`` on a fresh simulated world (``options``: how it is
    watched and recorded). A resumed run's robot is placed where the checkpoint left it,
    with fresh mocap noise for the new segment."""
    resume = options.resume
    start = resume.progress.last_world_pose if resume is not None else Pose2D(0.0, 0.0, 0.0)
    stream = "mocap" if options.segment == 1 else f"mocap/segment-{options.segment}"
    with QuteeSimulation(config.sim, start=start) as world:
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng_for(config.run.seed, stream))
        main, cleanup = session_main(config, robot, mocap, options)
        try:
            return run_simulated(main, world, speed=config.run.speed)
        finally:
            cleanup()


def run_simulated_session(config: ExperimentConfig, **options: Any) -> SessionSummary:
    """:func:`simulate` with the :class:`~scheduler.session_wiring.SessionOptions` given as
    keywords (``out``, ``on_episode``, ``run_dir``, ``resume``...)."""
    return simulate(config, SessionOptions(**options))
