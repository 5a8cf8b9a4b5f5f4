"""The learner node and its client in a session, on the simulated clock (in-process bus).

What the daemon does with a learner in another process is the same code with a zenoh bus
(``test_learner_processes.py``); here the node runs on threads beside the session.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt import messages as msg
from rfqd_rt.algorithm import RFQD, Plan
from rfqd_rt.calibration import is_model_pick
from rfqd_rt.compute_cost import selection_cost_s, training_cost_s
from rfqd_rt.recovery import Mode
from scheduler.episode import EpisodeReport, StopReason, episode_messages
from scheduler.protocol import learner as proto
from scheduler.protocol import topics
from scheduler.runtime.bus import Bus
from scheduler.runtime.clock import run_simulated
from scheduler.session import Session
from scheduler.simulated_run import run_simulated_session
from tests.helpers import FLIPPER, small_rfqd_config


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


def run_with(config, algorithm: RFQD) -> tuple[Session, list[EpisodeReport]]:  # type: ignore[no-untyped-def]
    """A simulated session of ``algorithm`` on its own in-process bus, and its reports."""
    reports: list[EpisodeReport] = []
    with QuteeSimulation(config.sim) as world:
        session = Session(
            config=config, robot=SimulatedQutee(world, config.robot),
            mocap=SimulatedMocap(world, config.mocap, np.random.default_rng(0)),
            algorithm=algorithm, bus=Bus(config.run.name), on_episode=reports.append,
        )  # fmt: skip
        run_simulated(session.run, world)
    return session, reports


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

    malformed = 0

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


def test_a_concurrent_robot_keeps_walking_while_the_model_trains_and_selects() -> None:
    config = small_rfqd_config(
        "run.schedule=concurrent", "run.evaluations=12", "learner.compute_scale=20"
    )
    summary, reports, session = run(config)
    gaps = [b.trace.start_s - a.trace.end_s for a, b in itertools.pairwise(reports)]
    # The BSP's shortlist is asked for before each controller ends: no standing for it, but
    # for the first selection after a model lands (asked for when it is needed).
    select_s = 20 * selection_cost_s(config)
    assert select_s > 1.0
    assert sum(gap > 0.05 for gap in gaps) <= summary.model_version
    assert max(gaps) <= select_s + 0.05
    assert summary.model_version >= 2  # retrainings (a few s each here) landed meanwhile
    assert session.learner is not None
    assert session.learner.stats.trainings >= 2
    assert "bsp" in {r.plan.reason for r in reports}


def test_after_losing_its_learner_a_session_selects_from_the_last_candidates() -> None:
    config = small_rfqd_config(
        "run.schedule=concurrent", "run.evaluations=14", "learner.fallback_candidates=3"
    )
    sessions: list[Session] = []
    reports: list[EpisodeReport] = []
    changes: list[tuple[str, str]] = []

    def started(session: Session) -> None:
        sessions.append(session)
        session.on_learner = lambda state, why: changes.append((state, why))

    def on_episode(report: EpisodeReport) -> None:
        reports.append(report)
        session = sessions[0]
        if report.index == 8:  # the node dies
            assert session.learner_node is not None
            assert session.learner is not None
            session.learner_node.close()
            session.learner._lose("killed by the test")

    summary = run_simulated_session(config, on_episode=on_episode, on_start=started)
    assert summary.evaluations == 14
    assert ("lost", "killed by the test") in changes
    after = [r.plan.reason for r in reports if r.index > 8]
    assert "bsp: stale candidates" in after
    allowed = {"bsp: stale candidates", "no candidate: variation", "recovery", "no safe candidate"}
    assert set(after) <= allowed
    assert after.count("bsp: stale candidates") <= 3  # each stale candidate is used once
    assert {r.model_version for r in reports if r.index > 8} == {reports[8].model_version}


def test_a_learner_leaving_while_the_run_stops_is_said_to_be_expected() -> None:
    config = small_rfqd_config("run.schedule=concurrent", "run.evaluations=20")
    sessions: list[Session] = []
    changes: list[tuple[str, str]] = []

    def started(session: Session) -> None:
        sessions.append(session)
        session.on_learner = lambda state, why: changes.append((state, why))

    def on_episode(report: EpisodeReport) -> None:
        session = sessions[0]
        if report.index == 4:  # a SIGTERM to the group: the daemon stops, its learner leaves
            assert session.learner is not None
            session.request_stop("SIGTERM received")
            session.learner._lose("learner x left the bus")

    summary = run_simulated_session(config, on_episode=on_episode, on_start=started)
    assert summary.evaluations < 20
    assert ("lost", "learner x left the bus (the run is stopping: SIGTERM received)") in changes


def test_the_client_on_a_wall_clock_loop_uses_results_as_they_arrive(robot_transitions) -> None:
    import asyncio

    from replay.buffer import TransitionBuffer
    from rfqd_rt.algorithm import Context, Outcome
    from rfqd_rt.pose import Pose2D
    from scheduler.learner.client import LearnerClient
    from scheduler.learner.node import LearnerNode
    from scheduler.runtime.bus import Bus

    config = small_rfqd_config()
    algorithm = RFQD(config)
    context = Context(pose=Pose2D(0.0, 0.0, 0.0), state=robot_transitions.states[0])
    for i in range(3):
        plan = algorithm.plan(context)
        algorithm.tell(plan, Outcome(-1.0, np.array([0.04 * i, 0.01]), 0.0))  # type: ignore[arg-type]
    buffer = TransitionBuffer(10_000)
    buffer.add(robot_transitions, execution=0)

    async def main():  # type: ignore[no-untyped-def]
        bus = Bus(config.run.name)  # in-process, on asyncio's own loop: the wall clock
        node = LearnerNode(bus, name="beside")
        client = LearnerClient(
            config=config, bus=bus, algorithm=algorithm, buffer=buffer, episodes=lambda: 1,
            reference_state=lambda: context.state,
        )  # fmt: skip
        node.start()
        client.start()
        client.attach_in_process()
        assert not client.simulated
        await client.between_executions()  # retrains, adopts, imagines
        selection = await client.select(context, "explore")
        await client.close()
        node.close()
        return selection

    selection = asyncio.run(main())
    assert (algorithm.model_version, algorithm.trained_at) == (1, 3)
    assert selection is not None
    assert selection.chosen


def test_a_measured_cost_charges_what_the_learner_took() -> None:
    config = small_rfqd_config(
        "run.schedule=sequential", "run.evaluations=5", "learner.cost=measured",
        "learner.compute_scale=50",
    )  # fmt: skip
    summary, reports, session = run(config)
    assert summary.evaluations == 5
    assert summary.model_version >= 1
    assert session.learner is not None
    busy = session.learner.stats.busy_s
    # The robot stood for 50 times what the jobs took on this machine.
    assert busy["training"] > 50 * 0.001
    stood = reports[3].trace.start_s - reports[2].trace.end_s
    assert stood >= busy["training"] / session.learner.stats.trainings - 0.05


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


class PlayedLearner:
    """A learner client on an in-process bus, with the test playing the learner: the syncs'
    ``next_seq`` and the numbers of the jobs sent are kept."""

    def __init__(self, robot_transitions, *settings: str) -> None:  # type: ignore[no-untyped-def]
        from replay.buffer import TransitionBuffer
        from scheduler.learner.client import LearnerClient
        from scheduler.protocol.payloads import unpack_sync
        from scheduler.runtime.bus import Bus

        config = small_rfqd_config(*settings)
        buffer = TransitionBuffer(1000)
        buffer.add(robot_transitions, execution=0)
        self.bus = Bus(config.run.name)
        self.syncs: list[int] = []
        self.sent: list[int] = []
        self.bus.subscribe_bytes(
            topics.SYNC_TOPIC, lambda p: self.syncs.append(unpack_sync(p).next_seq)
        )
        self.bus.subscribe(proto.LearnerJobMessage, lambda m: self.sent.append(m.seq), remote=False)
        self.client = LearnerClient(
            config=config, bus=self.bus, algorithm=RFQD(config), buffer=buffer,
            episodes=lambda: 1, reference_state=lambda: robot_transitions.states[0],
        )  # fmt: skip

    def answer_sync(self) -> None:
        self.bus.publish(proto.LearnerResultMessage(
            session=self.client._session, seq=0, cost_s=0.0, wall_s=0.0,
            result=proto.SyncOutcome(model_version=0, archive_size=0, buffer_rows=0),
        ))  # fmt: skip


def test_a_job_issued_while_the_learner_is_lost_takes_no_number(robot_transitions) -> None:
    # Jobs are numbered without gaps and a learner serves them in order. A coroutine that
    # resumes after a loss and a new sync (an imagined slice's commit) issued a job that was
    # never sent but took a number: the next learner waited for it forever (found by
    # bench/reliability/chaos.py).
    import asyncio

    from scheduler.learner.client import LearnerLostError

    async def main() -> tuple[int, list[int]]:
        played = PlayedLearner(robot_transitions)
        client = played.client
        client.start()
        client._found("first")
        played.answer_sync()
        await asyncio.sleep(0)
        client._issue(proto.ImagineJob(), "imagination", 0.01)  # sent: 1
        client._lose("gone")
        client._found("second")  # syncing, still lost
        with pytest.raises(LearnerLostError):
            await client._issue(proto.CommitJob(slice_seq=1), "imagination", 0.01).future
        played.answer_sync()
        await asyncio.sleep(0)
        client._issue(proto.ImagineJob(), "imagination", 0.01)
        await client.close()
        return played.syncs[-1], played.sent

    next_seq, sent = asyncio.run(main())
    assert sent[-1] == next_seq  # the second learner gets exactly the number it waits for


def test_a_learner_lost_before_its_sync_leaves_no_gap_for_the_next_one(robot_transitions) -> None:
    # Jobs issued while the first learner starts are queued for it; if it dies before its
    # sync they are dropped, and the next learner must not be told to wait for them (the
    # baseline taken at the start named the first of them: found by bench/reliability/chaos.py).
    import asyncio

    async def main() -> tuple[int, list[int]]:
        played = PlayedLearner(robot_transitions)
        client = played.client
        client.start()
        client._issue(proto.ImagineJob(), "imagination", 0.01)  # queued for the first: 1
        client._lose("died before it came up")
        client._found("second")
        played.answer_sync()
        await asyncio.sleep(0)
        client._issue(proto.ImagineJob(), "imagination", 0.01)
        await client.close()
        return played.syncs[-1], played.sent

    next_seq, sent = asyncio.run(main())
    assert sent == [next_seq]  # the one job sent is the one the learner waits for


def test_a_learner_that_comes_up_late_is_synced_again_until_it_answers(robot_transitions) -> None:
    # Counted from the spawn, "no learner came up" fired while the learner that had come up
    # was answering its sync (15 s on a loaded machine): the loss dropped the sync and the
    # learner, present all along, was never synced again (139 executions without a model).
    # The watchdog thread's calls (_why_lost, _abandon_sync, _retry_present) are made here.
    import asyncio
    import time

    from scheduler.learner.client import LearnerState

    async def main() -> None:
        played = PlayedLearner(robot_transitions)
        client = played.client
        timeout = client.config.learner.connect_timeout_s
        client.start()
        client._issue(proto.ImagineJob(), "imagination", 0.01)  # queued: the robot waits
        late = time.monotonic() + timeout + 1
        assert client._why_lost(late) == f"no learner came up within {timeout:.0f} s"
        client._on_presence("rfqd/qutee/learner/alive/slow", True)  # up: its sync is out
        assert len(played.syncs) == 1
        assert client._why_lost(late) is None  # answering its sync is not "never came up"
        client._abandon_sync()  # its sync unanswered for the timeout: go on without
        assert client.state is LearnerState.LOST
        assert client.why == f"learner slow did not answer its sync within {timeout:.0f} s"
        client._retry_present(time.monotonic())  # too soon after the last sync
        assert len(played.syncs) == 1
        client._retry_present(time.monotonic() + timeout)
        assert len(played.syncs) == 2  # synced again, and given twice as long
        assert client.roster.sync_timeout_s == 2 * timeout
        played.answer_sync()
        await asyncio.sleep(0)
        assert client.state is LearnerState.READY
        client._issue(proto.ImagineJob(), "imagination", 0.01)
        assert played.sent == [played.syncs[-1]]  # no gap: the job it waits for is sent
        await client.close()

    asyncio.run(main())


def test_a_spawned_learner_that_dies_while_lost_is_started_again(robot_transitions) -> None:
    # A loss respawns only a process already dead when it happens: one lost for silence
    # that died afterwards was never replaced.
    import asyncio

    class DeadProcess:
        def is_alive(self) -> bool:
            return False

    async def main() -> list[str]:
        played = PlayedLearner(robot_transitions)
        client = played.client
        spawned: list[str] = []
        client._spawn = lambda: spawned.append("learner")  # type: ignore[method-assign]
        client.start()
        client._lose("learner silent for 30 s")  # its process still alive then
        assert spawned == []
        client._process = DeadProcess()  # type: ignore[assignment]
        for _ in range(5):  # the watchdog's ticks; at most 3 respawns in a run
            client._retry_present(0.0)
        await client.close()
        return spawned

    assert asyncio.run(main()) == ["learner"] * 3


def test_a_learner_answers_only_the_newest_of_the_syncs_waiting_for_it() -> None:
    # A slow learner's unanswered syncs queue behind the one it is working on; each old one
    # answered in turn would make it later still for the one its daemon now waits for.
    import asyncio
    import threading

    from replay.buffer import TransitionBuffer
    from scheduler.learner.client import LearnerClient
    from scheduler.learner.node import LearnerNode

    config = small_rfqd_config()

    async def main() -> tuple[list[str], str | None]:
        bus = Bus(config.run.name)
        node = LearnerNode(bus, name="slow")
        client = LearnerClient(
            config=config, bus=bus, algorithm=RFQD(config), buffer=TransitionBuffer(100),
            episodes=lambda: 0, reference_state=lambda: np.zeros(1),
        )  # fmt: skip
        answered: list[str] = []
        bus.subscribe(proto.LearnerResultMessage, lambda m: answered.append(m.session),
                      remote=False)  # fmt: skip
        node.start()
        client.start()
        busy = threading.Event()
        node._imagine_pool.submit(busy.wait, 60.0)  # the worker is busy with earlier work
        client.roster.came_up("slow")
        client._found("slow")
        first = client._session
        client._abandon_sync()  # unanswered: lost, and synced again later
        client._retry_present(float("inf"))
        assert client._session != first
        busy.set()
        node.wait_idle()
        for _ in range(5):  # the worker posted its answer to this loop before it was idle
            await asyncio.sleep(0)
        await client.close()
        node.close()
        return answered, client._session

    answered, newest = asyncio.run(main())
    assert answered == [newest]


def test_a_controller_that_tipped_the_robot_bans_its_relatives_on_the_learner() -> None:
    # The robot's side discards a tipping controller; the learner must learn of it too, or
    # the BSP offers its close relatives, which the model predicts just as safe (in a
    # concurrent run at compute scale 2.95, 76 % of the picks near an earlier tipper tipped).
    config = small_rfqd_config("run.schedule=concurrent", "run.evaluations=8", "run.seed=2")
    flipped: list[int] = []

    class FlipsOnce(RFQD):
        def complete(self, context, request, selection):  # type: ignore[no-untyped-def]
            plan = super().complete(context, request, selection)
            if getattr(plan, "reason", "") == "bsp" and not flipped:
                flipped.append(self.evaluations)
                return dataclasses.replace(plan, genotype=np.array(FLIPPER), candidate_id=None)
            return plan

    session, reports = run_with(config, FlipsOnce(config))
    assert flipped, "no BSP pick in the run: nothing was flipped"
    ran_it = [r for r in reports if np.array_equal(r.plan.genotype, FLIPPER)]
    assert len(ran_it) == 1
    assert not ran_it[0].trace.completed
    np.testing.assert_array_equal(np.array(session.algorithm.tipped), [FLIPPER])
    node = session.learner_node
    assert node is not None
    assert node._state is not None
    banned = node._state.core.learner.imagination.tipped_genotypes
    np.testing.assert_array_equal(banned, [FLIPPER])
    # What the robot ran after it came from a learner that withheld FLIPPER's relatives.
    radius = config.imagination.tip_ban_radius
    after = [r.plan.genotype for r in reports if r.index > ran_it[0].index]
    assert after
    assert all(np.linalg.norm(np.asarray(g) - FLIPPER) >= radius for g in after)


@pytest.mark.parametrize("schedule", ["concurrent", "sequential"])
def test_before_recovering_the_daemon_asks_the_learner_which_elites_would_tip(
    schedule: str,
) -> None:
    # A margin as large as the fall limit: the model predicts every elite tips the robot.
    config = small_rfqd_config(f"run.schedule={schedule}", "run.evaluations=14", "run.seed=2",
                               "imagination.tip_margin_rad=1.0")  # fmt: skip
    answers: list[tuple[int, np.ndarray | None]] = []

    class RecoversOnce(RFQD):
        def plan(self, context):  # type: ignore[no-untyped-def]
            if self.model_ready and not answers:
                return self._recovery_plan(context, "recovery")  # as beyond the zone
            return super().plan(context)

        def complete_tip_check(self, context, request, tipping):  # type: ignore[no-untyped-def]
            answers.append((len(request.archive_ids), tipping))
            return super().complete_tip_check(context, request, tipping)

    session, reports = run_with(config, RecoversOnce(config))
    assert len(answers) == 1
    asked, tipping = answers[0]
    assert asked > 0
    assert tipping is not None
    np.testing.assert_array_equal(tipping, np.ones(asked, dtype=bool))
    recovered = [r for r in reports if r.mode is Mode.RECOVER]
    assert [r.plan.reason for r in recovered] == ["recovery: new controller"]
    assert recovered[0].plan.archive_id is None  # no elite run: each was predicted to tip
    assert session.learner is not None
    assert "tip_check" in session.learner.stats.round_trips_s


def test_a_lost_learners_fallback_withholds_what_the_tipping_stops_since_make_risky(
    robot_transitions,
) -> None:
    # The fallback is the learner's offer from before it was lost; the tipping stops since
    # must count against it as they would on the learner: the ban ball (always did) and the
    # tip risk (imagination.tip_risk_share; before, the fallback ignored it).
    import asyncio

    from rfqd_rt.imagination import Candidates
    from scheduler.protocol.payloads import pack_candidates

    near, far = np.full(24, 0.5), np.full(24, 0.1)
    step = np.eye(24)[:2] * 0.3  # 0.3 apart: outside the ban ball (0.05 here)
    ran_near, tips_near = near + step[0], near + step[1]
    executed = [ran_near, far + step[0], far + step[1], far - step[0]]

    def offer() -> Candidates:
        return Candidates(
            ids=np.array([1, 2]), genotypes=np.stack([near, far]), descriptors=np.zeros((2, 2)),
            fitness=np.zeros(2), heading_change=np.zeros(2), disagreement=np.zeros(2),
        )  # fmt: skip

    async def main() -> tuple[list[int], list[int], list[int]]:
        played = PlayedLearner(
            robot_transitions, "imagination.tip_risk_share=0.5",
            "imagination.tip_risk_neighbours=2", "imagination.tip_ban_radius=0.05",
        )  # fmt: skip
        client, algorithm = played.client, played.client.algorithm
        algorithm.executed = [g.copy() for g in executed]
        client.start()
        client._lose("gone")
        client._on_fallback(pack_candidates(offer(), session=client._session, model_version=1))
        before = client._stale.ids.tolist()  # no tipper yet: both kept
        stop = Plan(genotype=tips_near, mode=Mode.EXPLORE, reason="bsp: stale candidates")
        algorithm.discard(stop)
        client.told(stop, 5, tipped=True)
        after_stop = client._stale.ids.tolist()  # near's 2 nearest: ran_near, tips_near
        client._on_fallback(pack_candidates(offer(), session=client._session, model_version=1))
        arriving = client._stale.ids.tolist()  # an offer arriving after the stop: the same
        await client.close()
        return before, after_stop, arriving

    before, after_stop, arriving = asyncio.run(main())
    assert before == [1, 2]
    assert after_stop == [2]
    assert arriving == [2]


def test_a_new_learner_is_synced_with_the_controllers_that_tipped_the_robot(
    robot_transitions,
) -> None:
    # A learner that joins later (a restarted node, a resumed run) must ban them too.
    from scheduler.learner.core import LearnerCore
    from scheduler.protocol.payloads import pack_sync, unpack_sync

    played = PlayedLearner(robot_transitions)
    played.client.algorithm.tipped = [np.array(FLIPPER)]
    sync = unpack_sync(pack_sync(played.client._sync_payload()))
    np.testing.assert_array_equal(sync.tipped, [FLIPPER])
    core = LearnerCore(played.client.config, sync, shared=False)
    np.testing.assert_array_equal(core.learner.imagination.tipped_genotypes, [FLIPPER])


def test_a_fleet_core_marks_each_genotype_once_and_keeps_marks_across_the_first_model(
    robot_transitions,
) -> None:
    # A fleet's robots re-sync their whole lists into one shared core: each merge re-marked
    # every genotype (the lists, and the tip ban's distance matrix, grew with every
    # re-sync); and the first robot with a model replaced the core's imagination, dropping
    # the marks of the robots merged before it.
    import dataclasses

    from scheduler.learner.core import LearnerCore
    from scheduler.protocol.payloads import pack_sync, unpack_sync

    played = PlayedLearner(robot_transitions)
    first = unpack_sync(pack_sync(played.client._sync_payload()))
    walked, other = np.full(24, 0.5), np.full(24, 0.25)
    first = dataclasses.replace(
        first, weights=None, imagination=None, executed=walked[None], tipped=np.array([FLIPPER])
    )
    core = LearnerCore(played.client.config, first, shared=True)
    for _ in range(3):  # the same robot re-syncing
        core.merge(played.client.config, first)
    imagination = core.learner.imagination
    np.testing.assert_array_equal(imagination.tipped_genotypes, [FLIPPER])
    assert len(imagination.executed_genotypes) == 2  # walked, and FLIPPER (ran, tipped)
    # A second robot, the first with a model: its imagination is adopted, the marks stay.
    modelled = LearnerCore(played.client.config, first, shared=False).learner
    second = dataclasses.replace(
        first, weights=modelled.weights(), imagination=modelled.imagination.state(),
        executed=other[None], tipped=np.empty((0, 24)),
    )  # fmt: skip
    core.merge(played.client.config, second)
    assert core.weights is not None
    imagination = core.learner.imagination
    np.testing.assert_array_equal(imagination.tipped_genotypes, [FLIPPER])
    executed = {g.tobytes() for g in imagination.executed_genotypes}
    assert executed == {g.tobytes() for g in (walked, np.array(FLIPPER), other)}
    assert len(imagination.executed_genotypes) == 3


def test_a_runs_picks_state_the_calibration_fitted_on_the_picks_before() -> None:
    config = small_rfqd_config("run.schedule=sequential", "run.evaluations=9", "run.seed=4",
                               "imagination.calibration_min_picks=1")  # fmt: skip
    statuses: list[msg.StatusMessage] = []
    _, reports, session = run(
        config,
        on_start=lambda s: s.bus.subscribe(msg.StatusMessage, statuses.append, remote=False),
    )
    ratios: list[float] = []
    stated = 0
    for report in reports:
        plan = report.plan
        if not is_model_pick(plan.reason) or plan.disagreement is None:
            continue
        # The /episode states the factor the picks executed before this one give.
        episode, _ = episode_messages(report, evaluations=0)
        expected = float(np.median(ratios)) if ratios else 1.0
        assert episode.disagreement_scale == pytest.approx(expected)
        stated += 1
        if report.trace.completed:
            error = np.linalg.norm(report.descriptor - plan.predicted_descriptor)
            ratios.append(float(error) / max(plan.disagreement, 1e-4))
    assert stated >= 2
    assert len(set(ratios)) >= 2
    # /status states the factor of the moment: one of those the picks were stated with.
    factors = {1.0, session.algorithm.calibration.scale}
    factors |= {float(np.median(ratios[:k])) for k in range(1, len(ratios) + 1)}
    scales = [m.disagreement_scale for m in statuses]
    assert scales
    assert all(any(abs(x - f) < 1e-9 for f in factors) for x in scales if x is not None)
    assert any(x is not None and x != 1.0 for x in scales)


def test_a_variant_without_a_model_states_no_factor() -> None:
    statuses: list[msg.StatusMessage] = []
    run(
        small_rfqd_config("run.variant=no-da", "run.evaluations=3"),
        on_start=lambda s: s.bus.subscribe(msg.StatusMessage, statuses.append, remote=False),
    )
    assert statuses
    assert all(m.disagreement_scale is None for m in statuses)


def test_the_learner_publishes_a_last_status_when_it_stops() -> None:
    """A short run records the learner's final figures: its heartbeat is every second, so a
    stop between two would lose the last of them."""
    import asyncio
    import time

    from scheduler.learner.node import LearnerNode

    async def main() -> list[float]:
        bus = Bus("qutee")
        node = LearnerNode(bus, name="last")
        times: list[float] = []
        bus.subscribe(proto.LearnerStatusMessage, lambda m: times.append(time.monotonic()))
        node.start()
        stop = asyncio.Event()
        serving = asyncio.create_task(node.run(stop))
        await asyncio.sleep(0)  # the first heartbeat
        stop.set()
        await asyncio.wait_for(serving, timeout=30)
        node.close()
        bus.close()
        return times

    assert len(asyncio.run(main())) == 2  # the first heartbeat and the last, at the stop
