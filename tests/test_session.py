"""scheduler.session on the simulated Qutee: reset-free episodes, measurement, stop rules."""

from __future__ import annotations

import asyncio
import io
import itertools

import numpy as np
import pytest

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt.config import ExperimentConfig, parse_config
from rfqd_rt.qd import RandomControllers
from rfqd_rt.task import descriptor
from scheduler.clock import run_simulated
from scheduler.session import EpisodeReport, NoMocapError, StopReason, run_session
from scheduler.simulated_run import run_simulated_session


def session(config: ExperimentConfig, *, mocap_factory=None):
    reports: list[EpisodeReport] = []
    truths = []
    with QuteeSimulation(config.sim) as world:
        robot = SimulatedQutee(world, config.robot)
        mocap = (
            mocap_factory or (lambda w: SimulatedMocap(w, config.mocap, np.random.default_rng(0)))
        )(world)

        def on_episode(report: EpisodeReport) -> None:
            reports.append(report)
            truths.append(world.base_pose().to_pose2d())

        summary = run_simulated(
            lambda: run_session(
                config=config,
                robot=robot,
                mocap=mocap,
                algorithm=RandomControllers.from_config(
                    config, np.random.default_rng(config.run.seed)
                ),
                on_episode=on_episode,
            ),
            world,
        )
    return summary, reports, truths


def test_episodes_chain_without_reset_and_measure_the_robot() -> None:
    config = parse_config("", ["run.evaluations=4"])
    summary, reports, truths = session(config)
    assert summary.evaluations == 4
    assert summary.stop_reason == StopReason.EVALUATIONS
    for before, after in itertools.pairwise(reports):
        assert abs(after.start.x_m - before.end.x_m) < 0.005
        assert abs(after.start.y_m - before.end.y_m) < 0.005
    for report in reports:
        np.testing.assert_allclose(report.descriptor, descriptor(report.start, report.end))
        assert -np.pi <= report.fitness <= 0.0
        assert report.trace.completed
        assert len(report.trace.tick_times_s) == 250
        assert report.trace.missed_ticks == 0
    # Measured steps agree with the ground truth's (the centre is where the robot stood).
    steps = zip(itertools.pairwise(reports), itertools.pairwise(truths), strict=True)
    for (a, b), (ta, tb) in steps:
        measured = np.hypot(b.end.x_m - a.end.x_m, b.end.y_m - a.end.y_m)
        true = np.hypot(tb.x_m - ta.x_m, tb.y_m - ta.y_m)
        assert measured == pytest.approx(true, abs=0.005)
    # Stand (1 s), four executions, stand again.
    assert summary.simulated_s == pytest.approx(1.0 + 4 * 5.0 + 1.0, abs=0.1)


def test_same_seed_same_session() -> None:
    config = parse_config("", ["run.evaluations=2", "run.seed=5"])
    _, a, _ = session(config)
    _, b, _ = session(config)
    np.testing.assert_array_equal([r.descriptor for r in a], [r.descriptor for r in b])


def test_leaving_the_recovery_zone_ends_the_session() -> None:
    config = parse_config(
        "", ["zones.exploration_radius_m=0.005", "zones.recovery_radius_m=0.01", "zones.beta_m=0.0"]
    )
    summary, reports, _ = session(config)
    assert summary.stop_reason == StopReason.LEFT_RECOVERY_ZONE
    assert reports[-1].distance_from_centre_m > 0.01
    assert summary.evaluations == len(reports)


def test_a_fall_ends_the_session() -> None:
    config = parse_config("", ["robot.fall_tilt_rad=0.0001", "run.evaluations=5"])
    summary, reports, _ = session(config)
    assert summary.stop_reason == StopReason.FALL
    assert len(reports) == 1


def test_time_budget() -> None:
    config = parse_config("", ["run.duration_s=12.0"])
    summary, reports, _ = session(config)
    assert summary.stop_reason == StopReason.DURATION
    assert len(reports) == 3  # starts at 1 s (standing), 6 s and 11 s


def test_no_mocap_is_a_clear_error() -> None:
    class SilentMocap:
        async def frames(self):
            await asyncio.Event().wait()
            yield

    with pytest.raises(NoMocapError, match=r"no motion-capture frame within 2\.0 s"):
        session(parse_config("", ["run.evaluations=1"]), mocap_factory=lambda w: SilentMocap())


def test_run_simulated_session_prints_one_line_per_execution(capsys) -> None:

    out = io.StringIO()
    summary = run_simulated_session(
        parse_config("", ["run.evaluations=2", "run.speed=inf"]), out=out
    )
    lines = out.getvalue().splitlines()
    assert summary.evaluations == 2
    assert len(lines) == 2
    assert lines[0].startswith("eval    1  descriptor (")
    assert "fitness" in lines[0]
    assert "m from centre" in lines[0]
