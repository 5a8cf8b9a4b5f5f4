"""Wiring of a session on the simulated Qutee: world, driver, mocap, algorithm, printing."""

from __future__ import annotations

from typing import TextIO

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.qd import RandomControllers
from rfqd_rt.seeding import rng_for
from scheduler.clock import run_simulated
from scheduler.session import EpisodeReport, SessionSummary, run_session

__all__ = ["format_episode", "make_algorithm", "run_simulated_session"]


def make_algorithm(config: ExperimentConfig) -> RandomControllers:
    """The ask/tell object of ``run.variant``."""
    return RandomControllers(rng=rng_for(config.run.seed, "algorithm"))


def format_episode(report: EpisodeReport) -> str:
    bd = report.descriptor
    return (
        f"eval {report.index + 1:4d}  descriptor ({bd[0]:+.3f}, {bd[1]:+.3f}) m  "
        f"fitness {report.fitness:+.3f}  "
        f"at ({report.end.x_m:+.3f}, {report.end.y_m:+.3f}) m, yaw {report.end.yaw_rad:+.2f} rad, "
        f"{report.distance_from_centre_m:.3f} m from centre"
    )


def run_simulated_session(config: ExperimentConfig, *, out: TextIO | None = None) -> SessionSummary:
    """Run one session of ``config`` on a fresh simulated world, printing each execution."""

    def on_episode(report: EpisodeReport) -> None:
        if out is not None:
            print(format_episode(report), file=out, flush=True)

    with QuteeSimulation(config.sim) as world:
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng_for(config.run.seed, "mocap"))
        return run_simulated(
            lambda: run_session(
                config=config,
                robot=robot,
                mocap=mocap,
                algorithm=make_algorithm(config),
                on_episode=on_episode,
            ),
            world,
            speed=config.run.speed,
        )
