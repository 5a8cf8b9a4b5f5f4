"""A session on the simulated Qutee: the pybullet world, its driver and mocap, and the
simulated-time event loop (``run.speed``); the rest is :mod:`scheduler.session_wiring`."""

from __future__ import annotations

from collections.abc import Callable
from typing import TextIO

import zenoh

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from replay.checkpoint import Checkpoint
from replay.run_directory import RunDirectory
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.pose import Pose2D
from rfqd_rt.seeding import rng_for
from scheduler.clock import run_simulated
from scheduler.session import EpisodeReport, Session, SessionSummary
from scheduler.session_wiring import SessionOptions, make_algorithm, session_main

__all__ = ["make_algorithm", "run_simulated_session"]


def run_simulated_session(
    config: ExperimentConfig,
    *,
    out: TextIO | None = None,
    live: bool | None = None,
    on_episode: Callable[[EpisodeReport], None] | None = None,
    zenoh_session: zenoh.Session | None = None,
    on_start: Callable[[Session], None] = lambda session: None,
    on_end: Callable[[], None] = lambda: None,
    log_json: bool = False,
    run_dir: RunDirectory | None = None,
    resume: Checkpoint | None = None,
) -> SessionSummary:
    """Run one session of ``config`` on a fresh simulated world, printing to ``out`` (the
    options are :class:`~scheduler.session_wiring.SessionOptions`'). A resumed run's robot
    is placed where the checkpoint left it, with fresh mocap noise for the new segment."""
    options = SessionOptions(
        out=out, live=live, on_episode=on_episode, zenoh_session=zenoh_session,
        on_start=on_start, on_end=on_end, log_json=log_json, run_dir=run_dir, resume=resume,
    )  # fmt: skip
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
