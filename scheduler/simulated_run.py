"""Wiring of a session on the simulated Qutee: world, driver, mocap, algorithm, printing."""

from __future__ import annotations

from collections.abc import Callable
from typing import TextIO

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.seeding import rng_for
from scheduler.clock import run_simulated
from scheduler.progress import ProgressPrinter
from scheduler.session import EpisodeReport, SessionSummary, run_session

__all__ = ["make_algorithm", "run_simulated_session"]


def make_algorithm(config: ExperimentConfig) -> RFQD:
    """The ask/tell object of ``run.variant``."""
    return RFQD(config)


def run_simulated_session(
    config: ExperimentConfig,
    *,
    out: TextIO | None = None,
    live: bool | None = None,
    on_episode: Callable[[EpisodeReport], None] | None = None,
) -> SessionSummary:
    """Run one session of ``config`` on a fresh simulated world, printing to ``out``."""
    printer = ProgressPrinter(out, live=live) if out is not None else None

    def episode(report: EpisodeReport) -> None:
        if printer:
            printer.episode(report)
        if on_episode:
            on_episode(report)

    with QuteeSimulation(config.sim) as world:
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng_for(config.run.seed, "mocap"))
        try:
            return run_simulated(
                lambda: run_session(
                    config=config,
                    robot=robot,
                    mocap=mocap,
                    algorithm=make_algorithm(config),
                    on_episode=episode,
                    on_train=printer.trained if printer else lambda report: None,
                ),
                world,
                speed=config.run.speed,
            )
        finally:
            if printer:
                printer.close()
