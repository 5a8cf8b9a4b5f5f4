"""scheduler.session on the simulated Qutee: reset-free episodes, measurement, stop rules."""

from __future__ import annotations

import asyncio
import io
import itertools

import numpy as np
import pytest

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from replay.buffer import TransitionBuffer
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import ExperimentConfig, parse_config
from rfqd_rt.recovery import Mode
from rfqd_rt.task import descriptor
from scheduler.episode import EpisodeReport, StopReason
from scheduler.runtime.clock import run_simulated
from scheduler.session import NoMocapError, Session
from scheduler.simulated_run import run_simulated_session


def session(config: ExperimentConfig, *, mocap_factory=None, buffer=None):
    reports: list[EpisodeReport] = []
    truths = []
    with QuteeSimulation(config.sim) as world:
        robot = SimulatedQutee(world, config.robot)
        make_mocap = mocap_factory or (
            lambda w: SimulatedMocap(w, config.mocap, np.random.default_rng(0))
        )

        def on_episode(report: EpisodeReport) -> None:
            reports.append(report)
            truths.append(world.base_pose().to_pose2d())

        summary = run_simulated(
            Session(
                config=config, robot=robot, mocap=make_mocap(world), algorithm=RFQD(config),
                buffer=buffer, on_episode=on_episode,
            ).run,
            world,
        )  # fmt: skip
    return summary, reports, truths


RANDOM = ["run.variant=random"]


def test_episodes_chain_without_reset_and_measure_the_robot() -> None:
    buffer = TransitionBuffer(10_000)
    summary, reports, truths = session(
        parse_config("", [*RANDOM, "run.evaluations=4"]), buffer=buffer
    )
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
        assert report.trace.states.shape == (251, 37)
        assert report.trace.missed_ticks == 0
    # Measured steps agree with the ground truth's (the centre is where the robot stood).
    steps = zip(itertools.pairwise(reports), itertools.pairwise(truths), strict=True)
    for (a, b), (ta, tb) in steps:
        measured = np.hypot(b.end.x_m - a.end.x_m, b.end.y_m - a.end.y_m)
        true = np.hypot(tb.x_m - ta.x_m, tb.y_m - ta.y_m)
        assert measured == pytest.approx(true, abs=0.005)
    # Stand (1 s), four executions, stand again; 50 model transitions per execution.
    assert summary.simulated_s == pytest.approx(1.0 + 4 * 5.0 + 1.0, abs=0.1)
    assert len(buffer) == 200
    assert buffer.executions().tolist() == sorted(buffer.executions().tolist())


def test_states_are_in_the_run_frame() -> None:
    buffer = TransitionBuffer(10_000)
    _, reports, _ = session(parse_config("", [*RANDOM, "run.evaluations=2"]), buffer=buffer)
    first = buffer.transitions().states[0]
    np.testing.assert_allclose(first[:2], 0.0, atol=0.005)  # starts at the origin...
    assert first[3] == pytest.approx(1.0, abs=1e-3)  # ...heading along +x
    last = reports[-1].trace.states[-1]
    assert last[0] == pytest.approx(reports[-1].end.x_m, abs=0.005)


def test_same_seed_same_session() -> None:
    config = parse_config("", [*RANDOM, "run.evaluations=2", "run.seed=5"])
    _, a, _ = session(config)
    _, b, _ = session(config)
    np.testing.assert_array_equal([r.descriptor for r in a], [r.descriptor for r in b])


def test_leaving_the_recovery_zone_ends_the_session() -> None:
    config = parse_config(
        "",
        [
            *RANDOM,
            "zones.exploration_radius_m=0.005",
            "zones.recovery_radius_m=0.01",
            "zones.beta_m=0.0",
        ],
    )
    summary, reports, _ = session(config)
    assert summary.stop_reason == StopReason.LEFT_RECOVERY_ZONE
    # The watchdog stopped the robot mid-execution, just past the ring: not judged.
    assert 0.01 < reports[-1].distance_from_centre_m < 0.05
    assert not reports[-1].completed
    assert reports[-1].verdict is None
    assert summary.evaluations + summary.preempted == len(reports)
    assert summary.safety_events == 2  # crossed the exploration ring, then the recovery ring


def test_a_fall_ends_the_session() -> None:
    summary, reports, _ = session(
        parse_config("", [*RANDOM, "robot.fall_tilt_rad=0.0001", "run.evaluations=5"])
    )
    # Even standing tilts the body by more than that: stopped before the first controller.
    assert summary.stop_reason == StopReason.FALL
    assert reports == []
    assert summary.safety_events == 1


def test_time_budget() -> None:
    summary, reports, _ = session(parse_config("", [*RANDOM, "run.duration_s=12.0"]))
    assert summary.stop_reason == StopReason.DURATION
    assert len(reports) == 3  # starts at 1 s (standing), 6 s and 11 s


def test_no_mocap_is_a_clear_error() -> None:
    class SilentMocap:
        malformed = 0

        async def frames(self):
            await asyncio.Event().wait()
            yield

    with pytest.raises(NoMocapError, match=r"no motion-capture frame within 2\.0 s"):
        session(
            parse_config("", [*RANDOM, "run.evaluations=1"]), mocap_factory=lambda w: SilentMocap()
        )


def test_map_elites_grows_its_archive_until_the_robot_leaves_the_recovery_zone() -> None:
    out = io.StringIO()
    config = parse_config(
        "", ["run.variant=map-elites", "run.seed=4", "run.evaluations=60", "run.speed=inf"]
    )
    summary = run_simulated_session(config, out=out, live=False)
    printed = out.getvalue().splitlines()
    lines = [line for line in printed if line.startswith("eval ")]
    (stop,) = [line for line in printed if line.startswith("safety stop")]
    assert "left the recovery zone" in stop
    assert summary.stop_reason == StopReason.LEFT_RECOVERY_ZONE
    assert config.qd.initial_random < summary.evaluations < 60  # past the random phase
    assert len(lines) == summary.evaluations + summary.preempted
    assert summary.preempted == 1  # the last controller, stopped at the ring
    # The status counts real evaluations (what run.evaluations stops at), not executions.
    assert lines[-1].startswith(f"eval {len(lines):4d} ")
    assert f"evals {summary.evaluations}  archive" in lines[-1]
    sizes = [int(line.split("archive ")[1].split()[0]) for line in lines]
    assert sizes == sorted(sizes)
    assert sizes[-1] >= 8
    assert float(lines[-1].split("m from centre")[0].split()[-1]) > config.zones.recovery_radius_m


# A smaller ensemble and fewer imagined batches keep this end-to-end run short; the
# algorithm is the full RF-QD (model, imagination, BSP, recovery, controller update).
SHORT_RFQD = [
    "run.variant=rfqd", "run.seed=1", "run.evaluations=40", "model.hidden_units=64",
    "run.schedule=sequential",
    "model.max_epochs=10", "imagination.batch_size=64", "imagination.batches_per_evaluation=2",
]  # fmt: skip


@pytest.mark.slow
def test_rfqd_stays_inside_the_recovery_zone_while_its_archive_grows() -> None:
    config = parse_config("", SHORT_RFQD)
    summary, reports, truths = session(config)
    assert summary.stop_reason == StopReason.EVALUATIONS
    assert summary.evaluations == 40
    radius = config.zones.recovery_radius_m
    assert max(r.distance_from_centre_m for r in reports) < radius
    assert max(np.hypot(t.x_m, t.y_m) for t in truths) < radius  # the ground truth agrees
    sizes = [r.metrics.size for r in reports]
    assert sizes[-1] > sizes[config.qd.initial_random - 1]  # grew after the random start
    assert summary.model_version >= 3  # retrained after 10, 20, 30 evaluations
    assert summary.imagined_evaluations > 1000
    reasons = {r.plan.reason for r in reports}
    assert "bsp" in reasons
    assert {r.mode for r in reports} <= {Mode.EXPLORE, Mode.RECOVER}


def test_a_paced_run_keeps_to_the_wall_clock() -> None:
    """Once against the real wall clock (everything else runs on the simulated one): at
    --speed 4, 8 simulated seconds take at least 2 wall seconds, the one bound a loaded
    machine cannot break (the paced loop may never run ahead). How closely it keeps up is a
    measurement: ``python -m bench.perf.realtime``."""
    import time

    config = parse_config("", [*RANDOM, "run.speed=4", "run.duration_s=8"])
    started = time.perf_counter()
    summary = run_simulated_session(config)
    wall = time.perf_counter() - started
    # Stand, executions started before 8 s (at 1 and 6 s, 5 s each), stand again.
    assert summary.simulated_s == pytest.approx(12.0, abs=0.1)
    assert wall >= 0.95 * summary.simulated_s / 4
