"""The learner node and its client in a session, on the simulated clock (in-process bus).

What the daemon does with a learner in another process is the same code with a zenoh bus
(``test_learner_processes.py``); here the node runs on threads beside the session.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from conftest import small_rfqd_config

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt.algorithm import RFQD
from rfqd_rt.compute_cost import selection_cost_s, training_cost_s
from rfqd_rt.recovery import Mode
from scheduler import messages as msg
from scheduler.clock import run_simulated
from scheduler.session import EpisodeReport, Session, StopReason
from scheduler.simulated_run import run_simulated_session


def rows(reports: list[EpisodeReport]) -> list[tuple]:
    return [
        (r.index, r.plan.reason, r.mode.value, tuple(r.descriptor.tolist()), r.trace.start_s,
         r.fitness, r.model_version, r.metrics.qd_score)
        for r in reports
    ]  # fmt: skip


def run(config, on_start=lambda session: None):  # type: ignore[no-untyped-def]
    reports: list[EpisodeReport] = []
    sessions: list[Session] = []

    def started(session: Session) -> None:
        sessions.append(session)
        on_start(session)

    summary = run_simulated_session(config, on_episode=reports.append, on_start=started)
    return summary, reports, sessions[0]


@pytest.mark.parametrize("schedule", ["concurrent", "sequential"])
def test_the_same_seed_gives_the_same_run_in_either_schedule(schedule: str) -> None:
    config = small_rfqd_config(f"run.schedule={schedule}", "run.evaluations=9", "run.seed=4")
    first, a, _ = run(config)
    second, b, _ = run(config)
    assert rows(a) == rows(b)
    assert first.simulated_s == second.simulated_s
    assert first.model_version >= 2
    assert "bsp" in {r.plan.reason for r in a}


def test_a_sequential_robot_stands_for_the_modelled_cost_and_the_loop_keeps_beating() -> None:
    scale = 200.0
    config = small_rfqd_config("run.schedule=sequential", "run.evaluations=5",
                               f"learner.compute_scale={scale}")  # fmt: skip
    statuses: list[float] = []
    commands: list[float] = []
    trainings: list[msg.ModelMessage] = []

    def watch(session: Session) -> None:
        session.bus.subscribe(msg.StatusMessage, lambda m: statuses.append(m.time_s), remote=False)
        session.bus.subscribe(msg.CommandMessage, lambda m: commands.append(m.time_s),
                              remote=False)  # fmt: skip
        session.bus.subscribe(msg.ModelMessage, trainings.append, remote=False)

    reports: list[EpisodeReport] = []
    run_simulated_session(config, on_episode=reports.append, on_start=watch)
    # The first retraining is due after the random start (3 executions): the robot stood
    # from the end of the third execution to the start of the fourth for at least its cost.
    first_model = trainings[0]
    cost = scale * training_cost_s(config, transitions=first_model.transitions,
                                   epochs=first_model.epochs)  # fmt: skip
    stood_from, stood_to = reports[2].trace.end_s, reports[3].trace.start_s
    assert stood_to - stood_from >= cost + scale * selection_cost_s(config) - 0.01
    assert not [t for t in commands if stood_from + 0.05 < t < stood_to - 0.05]
    # ...while the heartbeat kept its period (the loop never blocked on learning).
    beats = [t for t in statuses if stood_from <= t <= stood_to]
    assert len(beats) >= int(cost) - 1
    assert np.allclose(np.diff(beats), config.watchdog.status_period_s, atol=0.02)


class SilencedMocap:
    """Simulated mocap that delivers nothing between two simulated times."""

    def __init__(self, inner: SimulatedMocap, silent_from_s: float, silent_to_s: float) -> None:
        self._inner, self._window = inner, (silent_from_s, silent_to_s)

    async def frames(self):  # type: ignore[no-untyped-def]
        async for frame in self._inner.frames():
            if not self._window[0] <= frame.receive_time_s < self._window[1]:
                yield frame


def test_a_mocap_dropout_during_a_sequential_retraining_still_stops_the_robot() -> None:
    config = small_rfqd_config("run.schedule=sequential", "run.evaluations=5",
                               "learner.compute_scale=500")  # fmt: skip
    safety: list[msg.SafetyMessage] = []
    with QuteeSimulation(config.sim) as world:
        session = Session(
            config=config, robot=SimulatedQutee(world, config.robot),
            mocap=SilencedMocap(SimulatedMocap(world, config.mocap, np.random.default_rng(0)),
                                17.0, 60.0),
            algorithm=RFQD(config),
        )  # fmt: skip
        session.bus.subscribe(msg.SafetyMessage, safety.append, remote=False)
        summary = run_simulated(session.run, world)
    # Three random executions end at 16 s; the retraining (about 20 s at this scale) starts
    # then, the robot standing; the mocap goes silent at 17 s: stale 0.5 s later.
    assert summary.stop_reason == StopReason.MOCAP_STALE
    assert summary.evaluations == 3
    (stop,) = [m for m in safety if m.event == "stop"]
    assert 17.4 < stop.time_s < 17.7


def test_a_concurrent_robot_keeps_walking_while_the_model_trains() -> None:
    config = small_rfqd_config("run.schedule=concurrent", "run.evaluations=10",
                               "learner.compute_scale=20")  # fmt: skip
    summary, reports, session = run(config)
    gaps = [b.trace.start_s - a.trace.end_s for a, b in itertools.pairwise(reports)]
    select_s = 20 * selection_cost_s(config) + 0.05  # the BSP's own cost, and a tick
    assert max(gaps) <= select_s
    assert summary.model_version >= 1  # trainings (each ~10 s here) landed meanwhile
    assert session.learner is not None
    assert session.learner.stats.trainings >= 1


def test_the_concurrent_schedule_never_recovers_for_want_of_a_candidate() -> None:
    # Wide zones: every execution starts inside the exploration zone.
    config = small_rfqd_config("run.schedule=concurrent", "run.evaluations=14",
                               "model.retrain_every=3")  # fmt: skip
    summary, reports, _ = run(config)
    assert summary.model_version >= 3
    assert all(r.mode is Mode.EXPLORE for r in reports)
    after_model = [r.plan.reason for r in reports if r.index >= config.qd.initial_random + 1]
    assert after_model.count("bsp") >= len(after_model) - 2


def test_the_session_reports_its_learner() -> None:
    config = small_rfqd_config("run.evaluations=4")
    statuses: list[msg.StatusMessage] = []
    _summary, _, session = run(
        config,
        on_start=lambda s: s.bus.subscribe(msg.StatusMessage, statuses.append, remote=False),
    )
    assert {s.learner for s in statuses} <= {"starting", "ready"}
    assert statuses[-1].learner == "ready"
    assert session.learner_node is not None
    assert session.learner_node.jobs_done > 0


def test_variants_without_a_model_have_no_learner() -> None:
    config = dataclasses.replace(
        small_rfqd_config("run.evaluations=2"),
        run=dataclasses.replace(small_rfqd_config().run, variant="no-da", evaluations=2),
    )
    _, _, session = run(config)
    assert session.learner is None
    assert session.learner_node is None
