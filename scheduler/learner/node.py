"""The learner node: training and QD in imagination, a zenoh node of its own.

It owns the model side of RF-QD (:class:`rfqd_rt.learning.ModelLearner`: the ensemble and
the imagined archive), a copy of the replay buffer it trains on and a replica of the real
archive (:class:`rfqd_rt.archive_replica.ArchiveReplica`), and meets its daemon only on the
bus, under ``rfqd/<robot>/``:

======================== ========= ===========================================================
key                      direction what
======================== ========= ===========================================================
``learner/alive/<id>``   out       zenoh liveliness token: the node is up (gone when it dies)
``learner/status``       out       heartbeat every second: activity, model, buffer, jobs
``learner/sync``         in        the state to start a run segment from (binary)
``transitions``          in        every execution's transitions (the daemon's own topic)
``learner/job``          in        jobs, numbered: train, adopt, imagine, commit, select,
                                   shortlist, tell, pick (a fleet's), snapshot
``learner/result``       out       one result per job, with its cost
``learner/progress``     out       a retraining's epochs so far
``learner/weights``      out       a trained model (binary, optimiser included)
``learner/state``        out       the imagination's state for a checkpoint (binary)
``learner/candidates``   out       the best candidates, for a daemon that loses its learner
======================== ========= ===========================================================

Jobs run strictly in their number's order on one *imagination* worker thread (adopt,
imagine, commit, select, tell, snapshot), so the imagined archive evolves the same way
whatever the timing; retrainings run on a *training* worker thread beside it, on a copy of
the data (a pure job), and their weights wait until the daemon says ``adopt``. A slice of
imagination is proposed and rolled out by its ``imagine`` job but judged into the archive
only by its ``commit``, which the daemon sends at the slice's (simulated) end: a selection
in between sees the archive as it was, as it would on the robot's computer.

Sharing, written down (the node's concurrency contract):

============================ ============================== ==================================
state                        who reads and writes           how
============================ ============================== ==================================
model, imagined archive,     the imagination worker only    jobs queued in seq order
archive replica, uncommitted
slices, trained weights by
version
replay buffer copy           the node's loop thread         transitions and the sync arrive
                                                            there; a retraining gets a copy
the retraining in flight     the training worker            its inputs are copies; its output
                                                            goes back through the loop thread
results, progress, status    published on the loop thread   ``call_soon_threadsafe``
============================ ============================== ==================================

The node runs as ``rfqd-rt learner`` (on any machine of the bus), spawned by the daemon
(``learner.mode = "local"``), or on threads beside a daemon whose bus has no zenoh session
(tests and benches: the same code, an in-process transport).
"""

# Long module: one protocol's server side; handlers, workers and heartbeat share one state.

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import os
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from replay.buffer import TransitionBuffer
from rfqd_rt import messages as msg
from rfqd_rt.archive import UnstructuredArchive
from rfqd_rt.archive_replica import ReplicaError
from rfqd_rt.compute_cost import (
    selection_cost_s,
    slice_cost_s,
    tip_check_cost_s,
    training_cost_s,
    unit_cost_s,
)
from rfqd_rt.config import ExperimentConfig, Override, parse_config
from rfqd_rt.learning import TrainingJob, run_training_job
from rfqd_rt.pose import Pose2D
from rfqd_rt.transitions import Transitions
from scheduler.learner.core import FleetShare, LearnerCore, judge_into
from scheduler.protocol import auth, topics
from scheduler.protocol import learner as proto
from scheduler.protocol.conversions import candidates_block, delta_from_message, select_outcome
from scheduler.protocol.payloads import (
    SyncPayload,
    pack_candidates,
    pack_tagged,
    unpack_sync,
)
from scheduler.runtime.bus import Bus, Subscription

__all__ = ["JOB_HANDLERS", "LOCAL_KEYS", "FleetShare", "LearnerNode", "learner_id"]

# Keys a learner may set for itself over what its daemon's sync says: where and how it
# computes, never what it computes.
LOCAL_KEYS = ("model.device", "model.threads")
# Publish the fallback candidates after this many commits (and when a re-sync's
# re-prediction is done).
_FALLBACK_EVERY = 8
_CANDIDATES_SHOWN = 16  # in a commit's result: the least uncertain few, for /candidates
_STATUS_PERIOD_S = 1.0


def learner_id() -> str:
    """``<host>-<pid>``: how a learner names itself on the bus."""
    return f"{socket.gethostname()}-{os.getpid()}"


@dataclass
class _Slice:
    genotypes: np.ndarray
    rollout: Any
    model_version: int


class _SessionState:
    """One run segment of one robot the node serves (replaced by every sync): its session,
    its slices of imagination in flight (numbered by its own jobs) and the core it uses."""

    def __init__(self, session: str, core: LearnerCore) -> None:
        self.session = session
        self.core = core
        self.slices: dict[int, _Slice] = {}


# Each job kind and the LearnerNode method that serves it on the imagination worker.
JOB_HANDLERS: dict[type, str] = {
    proto.TellJob: "_do_tell",
    proto.AdoptJob: "_do_adopt",
    proto.ImagineJob: "_do_imagine",
    proto.CommitJob: "_do_commit",
    proto.SelectJob: "_do_select",
    proto.PickJob: "_do_pick",
    proto.ShortlistJob: "_do_shortlist",
    proto.TipCheckJob: "_do_tip_check",
    proto.SnapshotJob: "_do_snapshot",
}


class LearnerNode:
    """The learner (module docstring), on ``bus``; :meth:`run` until closed.

    Args:
        robot: the robot whose ``rfqd/<robot>/`` keys it serves.
        bus: its bus (a zenoh session of its own, or the daemon's in-process bus).
        local_overrides: its own settings of :data:`LOCAL_KEYS` (e.g. ``model.device=cuda``).
        name: how it names itself (default :func:`learner_id`).
        fleet: the fleet it is one robot's node of (its core and workers are the fleet's).
    """

    def __init__(
        self,
        bus: Bus,
        *,
        local_overrides: Sequence[Override] = (),
        name: str | None = None,
        out: Any = None,
        fleet: FleetShare | None = None,
        key: bytes | None = None,
    ) -> None:
        self.bus = bus
        self.name = name or learner_id()
        self._key = key  # results and payloads are signed with it (scheduler.protocol.auth)
        self._overrides = list(local_overrides)
        self._out = out
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fleet = fleet
        if fleet is not None:  # one worker per track for the whole fleet: jobs in one order
            fleet.nodes.append(self)
            self._imagine_pool, self._train_pool = fleet.imagine_pool, fleet.train_pool
        else:
            self._imagine_pool = concurrent.futures.ThreadPoolExecutor(
                1, thread_name_prefix="imagination"
            )
            self._train_pool = concurrent.futures.ThreadPoolExecutor(
                1, thread_name_prefix="training"
            )
        self._state: _SessionState | None = None  # touched on the imagination worker only
        self._session: str | None = None  # the loop thread's view of it
        self._next_seq = 1
        self._jobs: dict[int, proto.LearnerJobMessage] = {}
        self._trains: list[proto.LearnerJobMessage] = []  # waiting for their transitions
        self._buffer: TransitionBuffer | None = None
        self._next_episode = 0
        self._early: dict[int, msg.TransitionsMessage] = {}
        self._busy = {"training": 0, "imagining": 0}
        self.jobs_done = 0
        self.dropped = 0
        self._subscriptions: list[Subscription] = []
        self._closed = asyncio.Event()
        self._summary = {"model_version": 0, "archive_size": 0, "candidates": 0}

    @property
    def buffer(self) -> TransitionBuffer | None:
        """Its robot's transitions (None before the first sync); the loop thread's."""
        return self._buffer

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> None:
        """Subscribe and announce (on the running loop); jobs are served from here on."""
        self._loop = asyncio.get_running_loop()
        b = self.bus
        self._subscriptions = [
            b.subscribe(proto.LearnerJobMessage, self._on_job),
            b.subscribe(msg.TransitionsMessage, self._on_transitions),
            b.subscribe_bytes(topics.SYNC_TOPIC, self._on_sync),
        ]
        # The token goes up last: whoever sees it may send at once.
        self._subscriptions.append(b.declare_presence(f"{topics.LIVELINESS_KEY}/{self.name}"))
        self._say(f"learner {self.name}: up on rfqd/{b.robot}/, waiting for its daemon")

    async def run(self, stop: asyncio.Event | None = None) -> None:
        """Serve until :meth:`close` (or ``stop`` is set), with a status heartbeat."""
        if self._loop is None:
            self.start()
        stop = stop or self._closed
        while not stop.is_set() and not self._closed.is_set():
            self._publish_status()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), _STATUS_PERIOD_S)
        if not self._closed.is_set():  # a last status: a short run records its final figures
            self._publish_status()

    def close(self) -> None:
        """Stop serving; work in flight finishes on its thread and is dropped."""
        self._closed.set()
        for subscription in self._subscriptions:
            subscription.close()
        self._subscriptions.clear()
        if self._fleet is None:  # a fleet's workers are the fleet's to stop
            self._imagine_pool.shutdown(wait=False, cancel_futures=True)
            self._train_pool.shutdown(wait=False, cancel_futures=True)

    def wait_idle(self, timeout_s: float = 60.0) -> None:
        """Block until the workers have finished what they were given (tests, shutdown)."""
        for pool in (self._imagine_pool, self._train_pool):
            with contextlib.suppress(RuntimeError):
                pool.submit(lambda: None).result(timeout_s)

    def _say(self, text: str) -> None:
        if self._out is not None:
            print(text, file=self._out, flush=True)

    # -- publishing (loop thread) ----------------------------------------------------------

    def _post(self, function: Callable[..., None], *args: Any) -> None:
        """Run ``function(*args)`` on the node's loop (from a worker thread)."""
        assert self._loop is not None
        with contextlib.suppress(RuntimeError):  # the loop has closed: nobody to tell
            self._loop.call_soon_threadsafe(function, *args)

    def _result(self, session: str, seq: int, outcome: Any, cost_s: float, wall_s: float) -> None:
        if self._closed.is_set():
            return
        self.jobs_done += 1
        cost = wall_s if self._cost_measured() else cost_s
        try:
            message = proto.LearnerResultMessage(
                session=session, seq=seq, cost_s=cost, wall_s=wall_s, result=outcome
            )
        except ValueError as err:  # e.g. a NaN: answer anyway, the daemon waits for it
            error = proto.ErrorOutcome(
                message=f"{outcome.kind}: unpublishable result ({err})"[:500]
            )
            message = proto.LearnerResultMessage(
                session=session, seq=seq, cost_s=cost, wall_s=wall_s, result=error
            )
        if self._key is not None:
            message = message.model_copy(update={"mac": auth.sign(self._key, message)})
        self.bus.publish(message)

    def _publish_bytes(self, topic: str, payload: bytes) -> None:
        if not self._closed.is_set():
            sealed = payload if self._key is None else auth.seal(self._key, payload)
            self.bus.publish_bytes(topic, sealed)

    def _cost_measured(self) -> bool:
        state = self._state
        return state is not None and state.core.config.learner.cost == "measured"

    def _publish_status(self) -> None:
        if self._busy["training"] and self._busy["imagining"]:
            activity = "training and imagining"
        elif self._busy["training"]:
            activity = "training"
        elif self._busy["imagining"]:
            activity = "imagining"
        else:
            activity = "idle" if self._session is not None else "waiting"
        s = self._summary
        self.bus.publish(
            proto.LearnerStatusMessage(
                learner=self.name, session=self._session, activity=activity,  # type: ignore[arg-type]
                model_version=s["model_version"], archive_size=s["archive_size"],
                buffer_rows=len(self._buffer) if self._buffer is not None else 0,
                candidates=s["candidates"], jobs=self.jobs_done,
                dropped_messages=self.dropped + self.bus.dropped,
            )
        )  # fmt: skip

    # -- the sync --------------------------------------------------------------------------

    def _on_sync(self, payload: bytes) -> None:
        try:
            sync = unpack_sync(payload)
            config = parse_config(sync.config_toml, self._overrides, source="the daemon's sync")
            buffer = self._sync_buffer(config, sync)
        except (ValueError, KeyError, TypeError, IndexError) as err:  # not a sync we can use
            self.dropped += 1
            self._say(f"learner {self.name}: dropped a sync: {err}")
            return
        # Everything of the previous session is dropped; jobs of the new one may already
        # have arrived (they are kept by number).
        self._session = sync.session
        self._next_seq = sync.next_seq
        self._jobs = {s: j for s, j in self._jobs.items() if j.session == sync.session}
        self._trains = []
        self._buffer = buffer
        self._next_episode = sync.episodes
        early, self._early = self._early, {}
        for message in sorted(early.values(), key=lambda m: m.episode):
            self._on_transitions(message)
        self._imagine_pool.submit(self._apply_sync, config, sync)
        self._drain()

    @staticmethod
    def _sync_buffer(config: ExperimentConfig, sync: SyncPayload) -> TransitionBuffer:
        """The sync's transitions in a buffer of this learner's own."""
        # More room than the daemon's buffer: a retraining names rows the daemon held when
        # it asked, and transitions that arrived since must not have pushed them out.
        capacity = config.model.buffer_capacity
        buffer = TransitionBuffer(capacity + max(capacity // 4, 5000))
        held = sync.buffer
        executions = np.asarray(held["executions"], dtype=np.int64)
        states, actions = np.asarray(held["states"]), np.asarray(held["actions"])
        next_states = np.asarray(held["next_states"])
        # Rows come oldest first and an execution's rows are contiguous.
        bounds = np.flatnonzero(np.diff(executions)) + 1
        for rows in np.split(np.arange(len(executions)), bounds):
            if len(rows):
                buffer.add(
                    Transitions(states[rows], actions[rows], next_states[rows]),
                    int(executions[rows[0]]),
                )
        buffer.total_added = int(held["total_added"])
        return buffer

    def _apply_sync(self, config: ExperimentConfig, sync: SyncPayload) -> None:
        if sync.session != self._session:  # a newer sync came meanwhile: answer that one
            return
        started = time.perf_counter()
        try:
            import torch

            # One torch thread per worker unless configured: deterministic arithmetic, and
            # the other core stays with the robot's loop when the learner runs beside it.
            torch.set_num_threads(config.model.threads or 1)
            state = self._session_state(config, sync)
        except Exception as err:  # on a worker thread: unanswered, the daemon would wait
            why = str(err) if isinstance(err, ValueError | ReplicaError) else repr(err)
            self._post(self._result, sync.session, 0, proto.ErrorOutcome(message=why), 0.0, 0.0)
            return
        self._state = state
        self._summarise(state)
        outcome = proto.SyncOutcome(
            model_version=state.core.model_version, archive_size=len(state.core.replica),
            buffer_rows=len(sync.buffer["executions"]),
        )  # fmt: skip
        wall = time.perf_counter() - started
        self._post(self._result, sync.session, 0, outcome, unit_cost_s(config), wall)
        self._post(self._say, f"learner {self.name}: serving session {sync.session} "
                   f"(model v{state.core.model_version}, {len(state.core.replica)} elites, "
                   f"{len(sync.buffer['executions'])} transitions)")  # fmt: skip

    def _session_state(self, config: ExperimentConfig, sync: SyncPayload) -> _SessionState:
        """On the imagination worker: a new core (one robot), or the fleet's, made by its
        first sync and merged into by the others."""
        fleet = self._fleet
        if fleet is None:
            return _SessionState(sync.session, LearnerCore(config, sync, shared=False))
        if fleet.core is None:
            fleet.core = LearnerCore(config, sync, shared=True)
        else:
            fleet.core.merge(config, sync)
        return _SessionState(sync.session, fleet.core)

    def _summarise(self, state: _SessionState) -> None:
        imagination = state.core.learner.imagination
        self._summary = {
            "model_version": state.core.model_version, "archive_size": len(state.core.replica),
            "candidates": len(imagination.archive),
        }  # fmt: skip

    # -- transitions (loop thread) ---------------------------------------------------------

    def _on_transitions(self, message: msg.TransitionsMessage) -> None:
        if self._buffer is None:
            self._early[message.episode] = message  # before the first sync
            return
        if message.episode < self._next_episode:
            return  # already in the buffer (came with the sync)
        self._early[message.episode] = message
        while self._next_episode in self._early:
            m = self._early.pop(self._next_episode)
            if m.states:
                self._buffer.add(
                    Transitions(np.array(m.states), np.array(m.actions), np.array(m.next_states)),
                    execution=m.episode,
                )
            self._next_episode += 1
        self._start_trainings()

    # -- jobs (loop thread) ----------------------------------------------------------------

    def _on_job(self, message: proto.LearnerJobMessage) -> None:
        if message.session != self._session:
            if self._session is None:
                self._jobs[message.seq] = message  # may belong to the sync on its way
            else:
                self.dropped += 1
            return
        if message.seq >= self._next_seq:
            self._jobs[message.seq] = message
            self._drain()

    def _drain(self) -> None:
        while self._next_seq in self._jobs:
            message = self._jobs.pop(self._next_seq)
            self._next_seq += 1
            if message.session != self._session:
                continue
            if isinstance(message.job, proto.TrainJob):
                self._trains.append(message)
                self._start_trainings()
            else:
                self._busy["imagining"] += 1
                self._imagine_pool.submit(self._run_job, message)

    def _start_trainings(self) -> None:
        """Start every waiting retraining whose transitions have all arrived."""
        waiting, self._trains = self._trains, []
        for message in waiting:
            job = message.job
            assert isinstance(job, proto.TrainJob)
            if self._buffer is None or self._next_episode < job.episodes:
                self._trains.append(message)
                continue
            try:
                transitions, executions = self._buffer.rows(job.first_row, job.rows)
                if len(executions) and executions.max() >= job.episodes:
                    raise ValueError(f"rows from episode {executions.max()} >= {job.episodes}")
                if self._fleet is not None:  # one model of every robot's transitions
                    transitions = self._fleet.with_other_robots(self, transitions)
            except ValueError as err:
                outcome = proto.ErrorOutcome(message=f"training data: {err}", resync=True)
                self._result(message.session, message.seq, outcome, 0.0, 0.0)
                continue
            self._busy["training"] += 1
            self._imagine_pool.submit(self._launch_training, message, transitions)

    def _launch_training(self, message: proto.LearnerJobMessage, transitions: Transitions) -> None:
        """On the imagination worker (which owns the weights): hand the job to training."""
        state = self._state
        if state is None or state.session != message.session or state.core.weights is None:
            weights = state.core.learner.weights() if state is not None else None
        else:
            weights = state.core.weights
        if state is None or weights is None:
            self._post(self._busy_done, "training")
            return
        job = message.job
        assert isinstance(job, proto.TrainJob)
        training = TrainingJob(weights, transitions, job.seed, job.trained_at)
        self._train_pool.submit(self._train, state, message, training)

    def _busy_done(self, track: str) -> None:
        self._busy[track] = max(0, self._busy[track] - 1)

    # -- the training worker ---------------------------------------------------------------

    def _train(
        self, state: _SessionState, message: proto.LearnerJobMessage, job: TrainingJob
    ) -> None:
        started = time.perf_counter()
        session, seq, config = message.session, message.seq, state.core.config
        n = len(job.transitions)

        def on_epoch(epochs: int, holdout_nll: float) -> None:
            self._post(
                self.bus.publish,
                proto.LearnerProgressMessage(
                    session=session, seq=seq, epochs=epochs, transitions=n,
                    elapsed_s=time.perf_counter() - started,
                    holdout_nll=holdout_nll if np.isfinite(holdout_nll) else None,
                ),
            )  # fmt: skip

        try:
            result = run_training_job(config, job, on_epoch=on_epoch)
        except Exception as err:  # report any failure of the job rather than die silently
            self._post(self._result, session, seq, proto.ErrorOutcome(message=f"training: {err}"),
                       0.0, time.perf_counter() - started)  # fmt: skip
            self._post(self._busy_done, "training")
            return
        wall = time.perf_counter() - started
        self._imagine_pool.submit(self._keep_trained, state, result.version, result.weights)
        r = result.report
        outcome = proto.TrainOutcome(
            version=result.version, trained_at=result.trained_at, transitions=r.transitions,
            epochs=r.epochs, train_nll=r.train_nll, holdout_nll=r.holdout_nll,
            holdout_nll_before=msg.finite_or_none(r.holdout_nll_before),
            holdout_mse=r.holdout_mse, duration_s=r.duration_s,
            weights_bytes=len(result.weights),
        )  # fmt: skip
        weights = pack_tagged(
            "weights", session=session, seq=seq, model_version=result.version,
            data=result.weights,
        )  # fmt: skip
        cost = training_cost_s(config, transitions=n, epochs=r.epochs)
        self._post(self._publish_bytes, topics.LEARNER_WEIGHTS_TOPIC, weights)
        self._post(self._result, session, seq, outcome, cost, wall)
        self._post(self._busy_done, "training")

    def _keep_trained(self, state: _SessionState, version: int, weights: bytes) -> None:
        state.core.trained[version] = weights

    # -- the imagination worker ------------------------------------------------------------

    def _run_job(self, message: proto.LearnerJobMessage) -> None:
        started = time.perf_counter()
        state = self._state
        try:
            if state is None or state.session != message.session:
                return
            outcome, cost = self._serve(state, message.seq, message.job)
            self._summarise(state)
        except ReplicaError as err:
            outcome, cost = proto.ErrorOutcome(message=str(err), resync=True), 0.0
        except Exception as err:  # a failed job is answered, never silently lost
            outcome, cost = proto.ErrorOutcome(message=f"{message.job.kind}: {err}"), 0.0
        finally:
            self._post(self._busy_done, "imagining")
        assert state is not None
        self._post(self._result, message.session, message.seq, outcome, cost,
                   time.perf_counter() - started)  # fmt: skip

    def _serve(self, state: _SessionState, seq: int, job: Any) -> tuple[Any, float]:
        """One job on the imagination worker: its outcome and modelled cost."""
        name = JOB_HANDLERS.get(type(job))
        if name is None:
            raise ValueError(f"unknown job {job!r}")
        return getattr(self, name)(state, seq, job)

    def _do_tell(self, state: _SessionState, seq: int, job: proto.TellJob) -> tuple[Any, float]:
        learner = state.core.learner
        core = state.core
        if isinstance(core.replica, UnstructuredArchive):  # the fleet's shared archive
            judge_into(core.replica, delta_from_message(job.archive))
            assert self._fleet is not None
            self._fleet.told(self.bus.robot, job, core.replica)
        else:
            core.replica.apply(delta_from_message(job.archive))
        if job.tipped:
            learner.mark_tipped(np.array(job.genotype), job.candidate_id)
        else:
            learner.mark_executed(np.array(job.genotype), job.candidate_id)
        return proto.TellOutcome(archive_size=len(core.replica)), 0.0

    def _do_adopt(self, state: _SessionState, seq: int, job: proto.AdoptJob) -> tuple[Any, float]:
        config, learner = state.core.config, state.core.learner
        if state.core.shared and job.version <= state.core.model_version:
            # Another robot of the fleet adopted this version (or a newer) already: two
            # retrainings from the same model get the same number; the first one wins.
            state.core.trained.pop(job.version, None)
            outcome = proto.AdoptOutcome(
                version=state.core.model_version, pending=learner.imagination.pending
            )
            return outcome, unit_cost_s(config)
        weights = state.core.trained.pop(job.version, None)
        if weights is None:
            raise ValueError(f"adopt: model v{job.version} was never trained here")
        state.core.trained = {v: w for v, w in state.core.trained.items() if v > job.version}
        learner.adopt(weights, np.array(job.reference_state))
        state.core.weights, state.core.model_version = weights, job.version
        state.slices.clear()  # rolled out on the previous model: void
        return (
            proto.AdoptOutcome(version=job.version, pending=learner.imagination.pending),
            unit_cost_s(config),
        )

    def _do_imagine(
        self, state: _SessionState, seq: int, job: proto.ImagineJob
    ) -> tuple[Any, float]:
        config, learner = state.core.config, state.core.learner
        genotypes = learner.propose() if learner.ready else None
        rolled = 0
        if genotypes is not None:
            state.slices[seq] = _Slice(genotypes, learner.rollout(genotypes),
                                       state.core.model_version)  # fmt: skip
            rolled = len(genotypes)
        return proto.ImagineOutcome(rolled_out=rolled), slice_cost_s(config)

    def _do_commit(self, state: _SessionState, seq: int, job: proto.CommitJob) -> tuple[Any, float]:
        config = state.core.config
        return self._commit(state, job.slice_seq), unit_cost_s(config)

    def _do_select(self, state: _SessionState, seq: int, job: proto.SelectJob) -> tuple[Any, float]:
        config, learner = state.core.config, state.core.learner
        pose = Pose2D(job.pose.x_m, job.pose.y_m, job.pose.yaw_rad)
        selection = learner.select(pose, np.array(job.state), job.purpose)
        if self._fleet is not None and selection.predicted_descriptor is not None:
            self._fleet.picked(self.bus.robot, selection.predicted_descriptor)
        return select_outcome(selection), selection_cost_s(config)

    def _do_pick(self, state: _SessionState, seq: int, job: proto.PickJob) -> tuple[Any, float]:
        if self._fleet is None:  # a single robot's learner has no one to tell
            return proto.PickOutcome(in_flight=0), 0.0
        count = self._fleet.picked(self.bus.robot, np.array(job.predicted_descriptor_m))
        return proto.PickOutcome(in_flight=count), 0.0

    def _do_shortlist(
        self, state: _SessionState, seq: int, job: proto.ShortlistJob
    ) -> tuple[Any, float]:
        config, learner = state.core.config, state.core.learner
        pose = Pose2D(job.pose.x_m, job.pose.y_m, job.pose.yaw_rad)
        pool = learner.shortlist(pose, np.array(job.state))
        offered = len(learner.imagination.candidates()) if learner.ready else 0
        elites = None
        if self._fleet is not None and isinstance(state.core.replica, UnstructuredArchive):
            # The daemon's final choice ranks novelty against the fleet's archive (and
            # the other robots' picks in flight), which it does not hold: they come
            # with the shortlist.
            elites = self._fleet.novelty_elites(self.bus.robot, state.core.replica)
        outcome = proto.ShortlistOutcome(
            offered=offered,
            model_version=state.core.model_version,
            shortlist=candidates_block(pool),
            archive_descriptors_m=(None if elites is None else [tuple(d) for d in elites.tolist()]),
        )
        return outcome, selection_cost_s(config)

    def _do_tip_check(
        self, state: _SessionState, seq: int, job: proto.TipCheckJob
    ) -> tuple[Any, float]:
        config, learner = state.core.config, state.core.learner
        tipping = learner.predicted_tipping(np.array(job.state), np.array(job.genotypes))
        outcome = proto.TipCheckOutcome(
            tipping=tipping.tolist(), model_version=state.core.model_version
        )
        return outcome, tip_check_cost_s(config, len(job.genotypes))

    def _do_snapshot(
        self, state: _SessionState, seq: int, job: proto.SnapshotJob
    ) -> tuple[Any, float]:
        config, learner = state.core.config, state.core.learner
        imagination = dict(learner.state())
        uncommitted = [s.genotypes for _, s in sorted(state.slices.items())]
        if uncommitted:  # proposed but not judged yet: to be re-predicted on resume
            imagination["pending"] = np.concatenate([*uncommitted, imagination["pending"]])
        # A fleet's model may be newer than the one this robot adopted (another robot
        # adopted since): its weights come along, so the checkpoint's pair matches.
        payload = pack_tagged(
            "state", session=state.session, seq=seq, model_version=state.core.model_version,
            tree=imagination, data=state.core.weights if state.core.shared else None,
        )  # fmt: skip
        self._post(self._publish_bytes, topics.LEARNER_STATE_TOPIC, payload)
        version = state.core.model_version
        return (
            proto.SnapshotOutcome(model_version=version, state_bytes=len(payload)),
            unit_cost_s(config),
        )

    def _commit(self, state: _SessionState, slice_seq: int) -> proto.CommitOutcome:
        learner = state.core.learner
        chunk = state.slices.pop(slice_seq, None)
        kept = 0
        if chunk is not None and chunk.model_version == state.core.model_version:
            kept = learner.insert(chunk.genotypes, chunk.rollout)
        state.core.commits += 1
        candidates = learner.imagination.candidates() if learner.ready else None
        count = len(candidates) if candidates is not None else 0
        best = np.empty(0, dtype=np.int64)
        if candidates is not None and count:
            best = np.argsort(candidates.disagreement, kind="stable")[:_CANDIDATES_SHOWN]
        limit = state.core.config.learner.fallback_candidates
        if (
            limit
            and count
            and (state.core.commits % _FALLBACK_EVERY == 0 or learner.imagination.pending == 0)
        ):
            fallback = learner.fallback_candidates(limit)
            payload = pack_candidates(
                fallback, session=state.session, model_version=state.core.model_version
            )
            self._post(self._publish_bytes, topics.FALLBACK_TOPIC, payload)
        return proto.CommitOutcome(
            kept=kept, candidates=count,
            imagined_evaluations=learner.imagination.imagined_evaluations,
            model_version=state.core.model_version,
            descriptors_m=[tuple(d) for d in candidates.descriptors[best].tolist()]
            if candidates is not None else [],
            disagreement_m=candidates.disagreement[best].tolist() if candidates is not None else [],
        )  # fmt: skip


def _warm_torch() -> None:
    """Do torch's one-time work before the liveliness token goes up, so that "up" means
    ready to answer a sync at once. Measured beside a test suite (2026-12-21): a first sync
    took 15 s, 8 of them importing torch and most of the other 7 the first
    ``torch.optim.Adam``, which imports ``torch._dynamo`` (8.4 s beside two runs); a second
    LearnerCore builds in 0.25 s. A throwaway optimiser does that work whatever torch loads
    lazily in a later version."""
    import torch

    torch.optim.Adam([torch.zeros(1, requires_grad=True)])


def run_learner_process(
    robot: str,
    bus_config: Any,
    local_overrides: Sequence[Override] = (),
    *,
    parent_pid: int | None = None,
    quiet: bool = False,
    fleet: str | None = None,
    fleet_robots: Sequence[str] = (),
    key: bytes | None = None,
) -> int:
    """``rfqd-rt learner`` and the daemon's spawned learner: serve ``robot`` (or, with
    ``fleet``, every robot of ``fleet_robots`` with one shared model and archive, published
    under ``rfqd/<fleet>/``) until SIGINT, SIGTERM, or (spawned) until the parent is gone."""
    import signal

    from scheduler.runtime.bus import open_zenoh

    if parent_pid is not None:  # spawned: Ctrl-C to the group is the daemon's to handle
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    robots = list(fleet_robots) if fleet is not None else [robot]

    _warm_torch()

    async def main() -> int:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for signum in (signal.SIGTERM,) + (() if parent_pid is not None else (signal.SIGINT,)):
            loop.add_signal_handler(signum, stop.set)
        with open_zenoh(bus_config) as session:
            out = None if quiet else sys.stdout
            buses = [Bus(r, session=session, loop=loop, limits=bus_config) for r in robots]
            share = None
            if fleet is not None:
                buses.append(Bus(fleet, session=session, loop=loop, limits=bus_config))
                share = FleetShare(buses[-1])
                share.start()
                if out is not None:
                    print(f"fleet learner {learner_id()}: one model and archive for "
                          f"{', '.join(robots)} (shared archive on rfqd/{fleet}/fleet/archive)",
                          file=out, flush=True)  # fmt: skip
            nodes = [
                LearnerNode(bus, local_overrides=local_overrides, out=out, fleet=share, key=key)
                for bus in buses[: len(robots)]
            ]
            for node in nodes:
                node.start()
            if parent_pid is not None:
                threading.Thread(
                    target=_watch_parent, args=(parent_pid, loop, stop), daemon=True
                ).start()
            try:
                await asyncio.gather(*(node.run(stop) for node in nodes))
            finally:
                for node in nodes:
                    node.close()
                if share is not None:
                    share.close()
                for bus in buses:
                    bus.close()
        return 0

    return asyncio.run(main())


def _watch_parent(parent_pid: int, loop: asyncio.AbstractEventLoop, stop: asyncio.Event) -> None:
    """A spawned learner outlives no daemon: stop when the parent is gone (even SIGKILLed)."""
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    with contextlib.suppress(RuntimeError):
        loop.call_soon_threadsafe(stop.set)
