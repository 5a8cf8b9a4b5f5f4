"""The daemon's side of the learner node: jobs over the bus, on the loop's clock.

:class:`LearnerClient` is a task of the session. It decides *when* the learner works (the
schedule, the clock master) and the learner node (:mod:`scheduler.learner.node`) does the
work, in its own process; they meet only on ``rfqd/<robot>/learner/...``.

**Schedules.** Both go through the same jobs:

- ``concurrent``: :meth:`run` retrains whenever the algorithm says so (the robot keeps
  walking on the current model; the new one is adopted when it is back) and runs up to
  ``imagination.batches_per_evaluation`` slices of imagination per real evaluation while
  the robot walks;
- ``sequential``: :meth:`between_executions` retrains when due, then runs those slices,
  and the executor awaits it while the robot stands (the loop keeps running the estimator,
  the watchdog, the heartbeat and operator commands meanwhile).

The executor asks :meth:`select` for the BSP's pick and :meth:`told` after each judged
execution (the archive's change goes to the learner's replica).

**Time.** On hardware the clock is the wall and a result is used when it arrives. In
simulation every job costs simulated time (:mod:`rfqd_rt.compute_cost`, scaled by
``learner.compute_scale``): a job issued at ``t`` starts when its track is free (slices of
imagination one after another; selections, snapshots and retrainings beside them), and its
result is delivered at ``start + cost`` by a timer of the loop, never earlier. Until the
result has really arrived the loop is *held* just before that time
(:meth:`scheduler.runtime.clock.SimulatedTimeEventLoop.hold`): the world waits for the learner,
never the reverse. A retraining's cost depends on its epochs, known at its end: its hold
follows the epochs reported so far (``learner/progress``). So a simulated run is the same
at any ``--speed``, concurrent or sequential, and the paper's training penalty appears
when the sequential robot stands for it.

**Presence.** The learner announces itself with a zenoh liveliness token; the client then
sends it a sync (the whole state to start from, in a new session) and the jobs follow. If
it vanishes (its process died, its host left the bus), stays silent for
``learner.timeout_s``, does not come up or answer its sync within
``learner.connect_timeout_s``, or says it is idle for ``learner.timeout_s`` while a job of
ours is unanswered (a job it never got: it is then synced again at once), the learner is
*lost*: jobs in flight are dropped, the robot goes on with the last model, selecting from
the last candidates the learner sent (then as no-DA does, from Iso+LineDD offspring), and
a learner that comes back is synced from the daemon's archive, buffer and last model and
adopted at its next retraining. One
that is up but unused while lost (it came up after the timeout, its sync went unanswered,
it fell silent) is sent a new sync at most once per ``learner.connect_timeout_s``, each
unanswered sync doubling the next one's wait (up to 16x), and a spawned learner whose
process died meanwhile is started again.

Which learner to sync next and how long its sync is waited for is the roster's
(:mod:`scheduler.learner.roster`, plain bookkeeping on the wall clock); this module acts on
it.
"""

# Long module: one protocol's daemon side; schedules, cost holds and loss move one job queue.

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import enum
import math
import multiprocessing
import os
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from replay.buffer import TransitionBuffer
from rfqd_rt import messages as msg
from rfqd_rt.algorithm import RFQD, Context, LearningSnapshot, Plan
from rfqd_rt.archive import knn_novelty
from rfqd_rt.archive_replica import ArchiveDelta, ArchiveDeltaTracker
from rfqd_rt.compute_cost import (
    selection_cost_s,
    slice_cost_s,
    tip_check_cost_s,
    training_cost_s,
    unit_cost_s,
)
from rfqd_rt.config import ExperimentConfig, config_to_mapping
from rfqd_rt.controller import GENOTYPE_DIM
from rfqd_rt.imagination import Candidates
from rfqd_rt.learning import Purpose, Selection, select_candidate
from rfqd_rt.messages import pose_message
from scheduler.learner.roster import LearnerRoster
from scheduler.protocol import auth, topics
from scheduler.protocol import learner as proto
from scheduler.protocol.conversions import (
    candidates_from_block,
    delta_message,
    empty_candidates,
    selection_from_outcome,
)
from scheduler.protocol.payloads import (
    SyncPayload,
    Tagged,
    compact_weights,
    pack_sync,
    unpack_candidates,
    unpack_tagged,
)
from scheduler.runtime.bus import Bus, Subscription
from scheduler.runtime.clock import Hold, SimulatedTimeEventLoop
from scheduler.runtime.errors import StartupError

__all__ = ["LearnerClient", "LearnerLostError", "LearnerState"]


class LearnerState(enum.Enum):
    STARTING = "starting"  # no learner synced yet: jobs wait for it
    READY = "ready"
    LOST = "lost"  # gone: the run goes on without it until one comes back


class LearnerLostError(RuntimeError):
    """The learner went away with this job in flight."""


# Tracks of simulated time: slices of imagination run one after the other; the rest beside.
_IMAGINATION, _SERVICE, _TRAINING, _NONE = "imagination", "service", "training", "none"
_WATCH_PERIOD_S = 0.25  # how often the wall-clock watchdog looks at the learner
_MAX_RESPAWNS = 3  # a local learner that keeps dying is not started a fourth time


@dataclass(eq=False)
class _Job:
    seq: int
    message: proto.LearnerJobMessage
    track: str
    start_s: float
    due_s: float | None  # None: known when the result arrives
    future: asyncio.Future
    needs_blob: str | None = None  # the binary topic its answer comes with
    timed: bool = True  # delivered at its simulated due time (else when it arrives)
    hold: Hold | None = None
    timer: asyncio.TimerHandle | None = None
    result: proto.LearnerResultMessage | None = None
    blob: Tagged | None = None
    deliver_on_arrival: bool = False
    issued_wall_s: float = field(default_factory=time.monotonic)


@dataclass(frozen=True, slots=True)
class _Baseline:
    """The state a sync gives a learner, but for the buffer and the job numbers."""

    archive: ArchiveDelta
    weights: bytes | None
    model_version: int
    imagination: Any
    executed: np.ndarray
    tipped: np.ndarray


@dataclass(frozen=True, slots=True)
class Delivered:
    """A job's answer as the executor or the schedule receives it."""

    outcome: Any
    cost_s: float  # scaled: the simulated time it took
    blob: Tagged | None = None


@dataclass
class _Stats:
    jobs: int = 0
    trainings: int = 0
    slices: int = 0
    selections: int = 0
    fallback_selections: int = 0
    losses: int = 0
    syncs: int = 0
    imagined_evaluations: int = 0
    candidates: int = 0
    busy_s: dict[str, float] = field(default_factory=dict)
    # Wall time from a job's issue to its result, by kind (bench/perf/realtime.py): at most the
    # last 10,000 of each.
    round_trips_s: dict[str, list[float]] = field(default_factory=dict)


class LearnerClient:
    """The learner's schedule and protocol for one session (module docstring).

    Args:
        config: the run's configuration.
        bus: the session's bus (zenoh, or in-process with a node attached by
            :meth:`attach_in_process`).
        algorithm: the real side; the client keeps its model version and snapshot current.
        buffer: the replay buffer (the learner's copy is synced from it).
        episodes: the next episode's index (what the buffer holds transitions below).
        reference_state: the state imagination re-syncs from (None before the first plan).
        on_trained: a new model is live (after the ``/model`` message is published).
        on_imagined: a slice was judged into the imagined archive.
        on_change: the learner became ready, or was lost (with why).
    """

    def __init__(
        self,
        *,
        config: ExperimentConfig,
        bus: Bus,
        algorithm: RFQD,
        buffer: TransitionBuffer,
        episodes: Callable[[], int],
        reference_state: Callable[[], np.ndarray | None],
        on_trained: Callable[[proto.TrainOutcome], None] = lambda outcome: None,
        on_imagined: Callable[[proto.CommitOutcome], None] = lambda outcome: None,
        on_change: Callable[[LearnerState, str], None] = lambda state, why: None,
    ) -> None:
        self.config = config
        self.bus = bus
        self.algorithm = algorithm
        self.buffer = buffer
        self._episodes = episodes
        self._reference_state = reference_state
        self._on_trained = on_trained
        self._on_imagined = on_imagined
        self._on_change = on_change
        self.state = LearnerState.STARTING
        self.learner: str | None = None  # the node served by, by its id
        self.why = "waiting for the learner"
        self.stats = _Stats()
        self._scale = config.learner.compute_scale
        self._session = ""
        self._seq = 0
        self._unsent = 0  # jobs issued while lost are numbered -1, -2...: never sent
        self._idle_since_wall: float | None = None  # the learner's status says idle since
        self._jobs: dict[int, _Job] = {}
        self._queued: list[proto.LearnerJobMessage] = []  # issued before the sync was answered
        self._track_free = {_IMAGINATION: -math.inf}
        self._tracker = ArchiveDeltaTracker()
        self._weights: dict[int, bytes] = {}  # trained, by version (until adopted)
        self._stale = empty_candidates()  # what to select from when the learner is lost
        self._allowance = 0  # slices of imagination left for this evaluation (concurrent)
        self._trained: tuple[proto.TrainOutcome, bytes] | None = None  # delivered, not adopted
        self._training: _Job | None = None
        self._wake = asyncio.Event()
        self._subscriptions: list[Subscription] = []
        self._process: Any = None
        self._respawns = 0
        self._in_process = False
        self._baseline: _Baseline | None = None
        self.roster = LearnerRoster(config.learner.connect_timeout_s)
        self._last_heard_wall = time.monotonic()
        self._started_wall = time.monotonic()
        self._watchdog: threading.Thread | None = None
        self._closing = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.candidates_offered = 0  # the learner's latest count of candidates
        self._prefetched: tuple[_Job, np.ndarray, int] | None = None
        self._key: bytes | None = None  # the learner's results must be signed with it
        self.forged = 0  # results and payloads refused for their MAC

    # -- lifecycle -------------------------------------------------------------------------

    @property
    def simulated(self) -> bool:
        """True when jobs take simulated time (a simulated loop, ``learner.cost`` not wall)."""
        return isinstance(self._loop, SimulatedTimeEventLoop) and self.config.learner.cost != "wall"

    def start(self) -> None:
        """Subscribe, watch for learners, spawn one (``learner.mode = "local"``); on the loop."""
        self._loop = asyncio.get_running_loop()
        # What the first learner starts from: the state now, when the session starts (a
        # deterministic moment), whenever it comes up; the jobs issued meanwhile follow it.
        self._baseline = self._state_now()
        b = self.bus
        self._subscriptions = [
            b.subscribe(proto.LearnerResultMessage, self._on_result),
            b.subscribe(proto.LearnerProgressMessage, self._on_progress),
            b.subscribe(proto.LearnerStatusMessage, self._on_status),
            b.subscribe_bytes(
                topics.LEARNER_WEIGHTS_TOPIC, self._on_blob(topics.LEARNER_WEIGHTS_TOPIC)
            ),
            b.subscribe_bytes(
                topics.LEARNER_STATE_TOPIC, self._on_blob(topics.LEARNER_STATE_TOPIC)
            ),
            b.subscribe_bytes(topics.FALLBACK_TOPIC, self._on_fallback),
        ]
        if b.remote:
            self._key = self._session_key()
            self._subscriptions.append(b.watch_presence(topics.LIVELINESS_KEY, self._on_presence))
            if self.config.learner.mode == "local":
                self._spawn()
            self._watchdog = threading.Thread(
                target=self._watch, name="learner-watchdog", daemon=True
            )
            self._watchdog.start()

    def _session_key(self) -> bytes | None:
        """The key the learner signs with: a new one for the learner this daemon spawns, the
        shared ``learner.key_file`` for a remote one (none without it)."""
        if self.config.learner.mode == "local":
            return auth.new_key()
        if self.config.learner.key_file:
            try:
                return auth.load_key(Path(self.config.learner.key_file))
            except ValueError as err:
                raise StartupError(str(err)) from None
        return None

    def _authentic(self, message: proto.LearnerResultMessage) -> bool:
        if self._key is None or auth.verify(self._key, message):
            return True
        self.forged += 1
        self.bus.dropped += 1
        return False

    def _unsealed(self, payload: bytes) -> bytes | None:
        if self._key is None:
            return payload
        data = auth.unseal(self._key, payload)
        if data is None:
            self.forged += 1
            self.bus.dropped += 1
        return data

    def attach_in_process(self, name: str = "in-process") -> None:
        """A node on this bus (no zenoh): it is present from the start."""
        self._in_process = True
        self._found(name)

    def _spawn(self) -> None:
        from scheduler.learner.node import run_learner_process

        endpoints = tuple(self.config.bus.listen) or tuple(self.config.bus.connect)
        if any(e.endswith(":0") for e in endpoints):
            raise RuntimeError("a local learner needs the daemon's actual endpoint")
        context = multiprocessing.get_context("spawn")
        bus = _client_bus(self.config, endpoints)
        self._process = context.Process(
            target=run_learner_process, name="rfqd-learner",
            args=(self.config.run.name, bus, _local_overrides(self.config)),
            kwargs={"parent_pid": os.getpid(), "quiet": True, "key": self._key}, daemon=True,
        )  # fmt: skip
        self._process.start()

    async def close(self) -> None:
        """Drop what is in flight, stop a spawned learner; the loop keeps running meanwhile."""
        self._closing.set()
        self._drop_jobs("the session ended")
        for subscription in self._subscriptions:
            subscription.close()
        self._subscriptions.clear()
        process = self._process
        if process is not None and process.is_alive():
            process.terminate()
            await asyncio.get_running_loop().run_in_executor(None, process.join, 10.0)
            if process.is_alive():
                process.kill()

    # -- presence and sync -----------------------------------------------------------------

    def _on_presence(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        if alive:
            self.roster.came_up(name)
            if self.state is not LearnerState.READY and self.roster.syncing is None:
                self._found(name)
            return
        self.roster.went(name)
        if name == self.learner:
            self._lose(f"learner {name} left the bus")
            self._sync_another()

    def _sync_another(self) -> None:
        """Give the session to a learner that is up, if there is one: the one sent a sync
        longest ago (never, first), so that several present learners take turns."""
        name = self.roster.next_to_try()
        if name is not None and not self._closing.is_set():
            self._found(name)

    def _abandon_sync(self) -> None:
        """A sync unanswered for its wait (``learner.connect_timeout_s``, doubled for each
        of this learner's syncs unanswered before): while starting, the run goes
        on without a learner (lost); then the next learner up has a go, this one included
        (:meth:`_retry_present`): abandoning it for good left a learner that was merely
        slow, e.g. on a loaded machine, unused for the rest of the run."""
        waited_s = self.roster.sync_timeout_s
        name = self.roster.sync_missed()
        if name is None:
            return
        if self.state is LearnerState.STARTING:
            self._lose(f"learner {name} did not answer its sync within {waited_s:.0f} s")
        else:
            self._sync_another()

    def _retry_present(self, now_wall: float) -> None:
        """While lost: sync a learner that is up but unused (its sync was dropped by the
        loss or abandoned), at most once per ``learner.connect_timeout_s``; start our own
        learner again if its process has died since (a loss only respawns one that was
        already dead). On the loop; the watchdog calls it."""
        lost = self.state is LearnerState.LOST
        if not lost or self.roster.syncing is not None or self._closing.is_set():
            return
        self._respawn_if_dead()
        if self.roster.retry_due(now_wall):
            self._sync_another()

    def _found(self, name: str) -> None:
        """A learner is up: give it a new session and the whole state to start from."""
        self.learner = name
        self._session = uuid.uuid4().hex[:16]
        self._idle_since_wall = None
        self.roster.sync_sent(name, time.monotonic())  # its wait: doubled per miss (roster)
        self._heard()
        payload = self._sync_payload()
        self._baseline = None  # later syncs (after a loss) start from the state then
        # Untimed: jobs wait for the sync anyway, and their times were fixed when issued.
        job = self._new_job(None, _NONE, None, timed=False)
        job.future.add_done_callback(lambda f: self._synced(f, name))
        if self.bus.remote:
            # A big state (a resumed run's buffer) is packed and sent off the loop.
            assert self._loop is not None
            self.bus.prepare(topics.SYNC_TOPIC)
            self._loop.run_in_executor(
                None,
                lambda: self.bus.publish_bytes(topics.SYNC_TOPIC, pack_sync(payload), local=False),
            )
        else:
            self.bus.publish_bytes(topics.SYNC_TOPIC, pack_sync(payload))

    def _state_now(self) -> _Baseline:
        a = self.algorithm
        snapshot = a.snapshot
        return _Baseline(
            archive=self._tracker.full(a.archive),
            weights=snapshot.weights if snapshot is not None else None,
            model_version=a.model_version,
            imagination=snapshot.imagination if snapshot is not None else None,
            executed=np.array(a.executed).reshape(-1, GENOTYPE_DIM),
            tipped=np.array(a.tipped).reshape(-1, GENOTYPE_DIM),
        )  # fmt: skip

    def _sync_payload(self) -> SyncPayload:
        """The session's baseline for the first learner, the state now for a later one;
        with the buffer as it is now (a training names its rows, so more does no harm)."""
        base = self._baseline or self._state_now()
        return SyncPayload(
            # The first job it will be sent: the oldest still queued, or the next to be
            # issued. (Not the baseline's: jobs issued and dropped since it was taken, when
            # an earlier learner was lost before its sync, would be a gap it waits on.)
            session=self._session,
            next_seq=min((m.seq for m in self._queued), default=self._seq + 1),
            config_toml=tomli_w.dumps(config_to_mapping(self.config)),
            episodes=self._episodes(), archive=base.archive, buffer=self.buffer.state(),
            weights=base.weights, model_version=base.model_version,
            imagination=base.imagination, executed=base.executed, tipped=base.tipped,
        )  # fmt: skip

    def _synced(self, future: asyncio.Future, name: str) -> None:
        self.roster.sync_dropped()  # answered or dropped, this sync is no longer out
        if future.cancelled() or future.exception() is not None:
            return
        delivered = future.result()
        if isinstance(delivered.outcome, proto.ErrorOutcome):
            self._lose(f"learner {name} refused the sync: {delivered.outcome.message}")
            return
        self.stats.syncs += 1
        self.roster.sync_answered(name)
        self._set_state(LearnerState.READY, f"learner {name} ready")
        queued, self._queued = self._queued, []
        for message in queued:
            self._send(message)
        self._wake.set()

    def _set_state(self, state: LearnerState, why: str) -> None:
        if state is self.state and why == self.why:
            return
        self.state, self.why = state, why
        self._on_change(state, why)

    def _lose(self, why: str) -> None:
        """The learner is gone: drop its jobs, let the world go on, keep the last model."""
        if self.state is LearnerState.LOST:
            return
        self.stats.losses += 1
        self.roster.sync_dropped()
        self._set_state(LearnerState.LOST, why)
        self._drop_jobs(why)
        self._queued.clear()
        self._trained = None
        self._wake.set()
        self._respawn_if_dead()

    def _respawn_if_dead(self) -> None:
        """Our own learner's process died: start another (at most _MAX_RESPAWNS a run)."""
        process = self._process
        died = process is not None and not process.is_alive() and not self._closing.is_set()
        if died and self._respawns < _MAX_RESPAWNS:
            self._respawns += 1
            self._spawn()

    def _drop_jobs(self, why: str) -> None:
        for job in list(self._jobs.values()):
            self._finish(job)
            if not job.future.done():
                job.future.set_exception(LearnerLostError(why))
                job.future.exception()  # retrieved: nobody need await a dropped job
        self._training = None

    def _heard(self, _message: object = None) -> None:
        self._last_heard_wall = time.monotonic()

    def _on_status(self, message: proto.LearnerStatusMessage) -> None:
        self._heard()
        if message.session == self._session and message.learner == self.learner:
            self._idle_since_wall = (
                None if message.activity != "idle"
                else self._idle_since_wall or time.monotonic()
            )  # fmt: skip

    def _watch(self) -> None:
        """Wall-clock watchdog (a thread: a held simulated loop runs no timers)."""
        while not self._closing.wait(_WATCH_PERIOD_S):
            try:
                why = self._why_lost(time.monotonic())
            except RuntimeError:  # the jobs changed under us: look again next time
                continue
            if why is not None and self._loop is not None:
                with contextlib.suppress(RuntimeError):
                    self._loop.call_soon_threadsafe(self._lost_by_watchdog, why)
            now = time.monotonic()
            stuck = self.roster.stuck(now)
            if self._loop is not None and (stuck or self.state is LearnerState.LOST):
                with contextlib.suppress(RuntimeError):
                    if stuck:
                        self._loop.call_soon_threadsafe(self._abandon_sync)
                    else:
                        self._loop.call_soon_threadsafe(self._retry_present, now)

    def _lost_by_watchdog(self, why: str) -> None:
        name = self.learner if why.startswith("learner out of step") else None
        self._lose(why)
        if name is not None and name in self.roster.present and not self._closing.is_set():
            self._found(name)  # still there and talking: start it again from the state now

    def _why_lost(self, now: float) -> str | None:
        """Why the learner counts as lost now (None: it does not)."""
        c = self.config.learner
        waiting = any(j.result is None and j.timed for j in list(self._jobs.values()))
        silent_s = now - self._last_heard_wall
        if self.state is LearnerState.READY and waiting and silent_s > c.timeout_s:
            return f"learner silent for {c.timeout_s:.0f} s"
        idle = self._idle_since_wall
        if self.state is LearnerState.READY and idle is not None and now - idle > c.timeout_s:
            # Talking, idle, and a job of ours unanswered since before it fell idle: a job
            # it never received. Lost and synced again (_watch), not waited for forever.
            unanswered = [j for j in list(self._jobs.values())
                          if j.result is None and j.message is not None
                          and j.issued_wall_s < idle]  # fmt: skip
            if unanswered:
                return f"learner out of step: job {min(j.seq for j in unanswered)} unanswered"
        # Once one has come up (its sync is out) the sync's own timeout applies (_watch):
        # counted from the spawn, this lost a learner that came up late in its sync.
        starting = self.state is LearnerState.STARTING and waiting and self.roster.syncing is None
        if starting and now - self._started_wall > c.connect_timeout_s:
            return f"no learner came up within {c.connect_timeout_s:.0f} s"
        process = self._process
        if process is not None and not process.is_alive() and self.state is not LearnerState.LOST:
            return f"the learner process exited (status {process.exitcode})"
        return None

    # -- jobs ------------------------------------------------------------------------------

    def _new_job(
        self,
        job: Any,
        track: str,
        cost_s: float | None,
        blob: str | None = None,
        *,
        timed: bool = True,
    ) -> _Job:
        """Issue ``job`` now (None: the sync, number 0); a timed job's result is delivered at
        its start + ``cost_s`` (scaled; None: known from the result)."""
        assert self._loop is not None
        now = self._loop.time()
        message = None
        seq = 0
        if job is not None and self.state is LearnerState.LOST:
            # Never sent: it must not take a number, or the next learner would wait for
            # that number forever (the jobs are numbered without gaps, module docstring).
            self._unsent -= 1
            seq = self._unsent
        elif job is not None:
            self._seq += 1
            seq = self._seq
            message = proto.LearnerJobMessage(session=self._session or "-", seq=seq, job=job)
        start = max(now, self._track_free[track]) if track in self._track_free else now
        modelled = self.config.learner.cost == "modelled"
        due = start + self._scale * cost_s if (cost_s is not None and modelled) else None
        if timed and track in self._track_free and due is not None:
            self._track_free[track] = due
        entry = _Job(seq, message, track, start, due if timed else None,  # type: ignore[arg-type]
                     self._loop.create_future(), blob, timed=timed)  # fmt: skip
        self._jobs[seq] = entry
        self.stats.jobs += 1
        if timed and self.simulated:
            assert isinstance(self._loop, SimulatedTimeEventLoop)
            entry.hold = self._loop.hold(due if due is not None else start)
            if due is not None:
                entry.timer = self._loop.call_at(due, self._deliver, entry)
        if message is not None:
            self._send(message)
        return entry

    def _send(self, message: proto.LearnerJobMessage) -> None:
        """Publish a job, or keep it for when the learner has answered its sync."""
        if self.state is not LearnerState.READY or self.roster.syncing is not None:
            self._queued.append(message)
            return
        if message.session != self._session:  # issued before the sync named the session
            message = message.model_copy(update={"session": self._session})
        self.bus.publish(message)

    def _issue(
        self, job: Any, track: str, cost_s: float | None, blob: str | None = None,
        *, timed: bool = True,
    ) -> _Job:  # fmt: skip
        entry = self._new_job(job, track, cost_s, blob, timed=timed)
        if self.state is LearnerState.LOST:
            self._finish(entry)
            entry.future.set_exception(LearnerLostError(self.why))
            entry.future.exception()
        return entry

    def _on_result(self, message: proto.LearnerResultMessage) -> None:
        if not self._authentic(message):
            return  # forged: not the learner's (it does not even count as hearing from it)
        self._heard()
        if message.session != self._session:
            return  # a previous session's
        entry = self._jobs.get(message.seq)
        if entry is None or entry.result is not None:
            return
        entry.result = message
        if entry.message is not None:
            trips = self.stats.round_trips_s.setdefault(entry.message.job.kind, [])
            trips.append(time.monotonic() - entry.issued_wall_s)
            del trips[:-10_000]
        outcome = message.result
        if isinstance(outcome, proto.ErrorOutcome) and outcome.resync and entry.seq != 0:
            name = self.learner
            self._lose(f"learner out of step: {outcome.message}")
            if name is not None and not self._closing.is_set():
                self._found(name)  # still there: start it again from the state now
            return
        self._maybe_arrived(entry)

    def _on_blob(self, topic: str) -> Callable[[bytes], None]:
        kind = {topics.LEARNER_WEIGHTS_TOPIC: "weights", topics.LEARNER_STATE_TOPIC: "state"}[topic]

        def on_blob(sealed: bytes) -> None:
            payload = self._unsealed(sealed)
            if payload is None:
                return
            self._heard()
            try:
                tagged = unpack_tagged(kind, payload)
            except ValueError:
                self.bus.dropped += 1
                return
            entry = self._jobs.get(tagged.seq)
            if tagged.session != self._session or entry is None or entry.needs_blob != topic:
                return
            entry.blob = tagged
            self._maybe_arrived(entry)

        return on_blob

    def _maybe_arrived(self, entry: _Job) -> None:
        result = entry.result
        if result is None:
            return
        failed = isinstance(result.result, proto.ErrorOutcome)
        if entry.needs_blob is not None and entry.blob is None and not failed:
            return
        assert self._loop is not None
        if not entry.timed or not self.simulated:
            self._deliver(entry)
            return
        if entry.due_s is None:  # known now: a retraining's epochs, or a measured cost
            entry.due_s = max(entry.start_s + self._scale * result.cost_s, self._loop.time())
            if entry.track in self._track_free:
                self._track_free[entry.track] = max(self._track_free[entry.track], entry.due_s)
            entry.timer = self._loop.call_at(entry.due_s, self._deliver, entry)
        if entry.hold is not None:
            entry.hold.release()  # the timer at the due time delivers it
        if entry.deliver_on_arrival:
            self._deliver(entry)

    def _on_progress(self, message: proto.LearnerProgressMessage) -> None:
        self._heard()
        entry = self._jobs.get(message.seq)
        if message.session != self._session or entry is None or entry.hold is None:
            return
        if self.config.learner.cost == "modelled":
            done = training_cost_s(self.config, transitions=message.transitions,
                                   epochs=message.epochs)  # fmt: skip
        else:
            done = message.elapsed_s
        entry.hold.move_to(entry.start_s + self._scale * done)

    def _deliver(self, entry: _Job) -> None:
        if entry.future.done():  # its waiter gave up (a stop during a sequential wait)
            self._finish(entry)
            return
        if entry.result is None:  # only if the hold was lifted early: deliver on arrival
            entry.deliver_on_arrival = True
            return
        self._finish(entry)
        result = entry.result
        cost = (entry.due_s - entry.start_s) if entry.due_s is not None else result.cost_s
        track = entry.track
        self.stats.busy_s[track] = self.stats.busy_s.get(track, 0.0) + cost
        entry.future.set_result(Delivered(result.result, cost, entry.blob))

    def _finish(self, entry: _Job) -> None:
        self._jobs.pop(entry.seq, None)
        if entry.hold is not None:
            entry.hold.release()
        if entry.timer is not None:
            entry.timer.cancel()

    def _on_fallback(self, sealed: bytes) -> None:
        payload = self._unsealed(sealed)
        if payload is None:
            return
        self._heard()
        try:
            candidates, tagged = unpack_candidates(payload)
        except ValueError:
            self.bus.dropped += 1
            return
        if tagged.session == self._session:
            executed = self.algorithm.executed
            for genotype in executed[-64:]:  # judged since the learner picked them
                candidates = candidates.without(genotype)
            self._stale = self._without_tippers(candidates)

    def _without_tippers(self, candidates: Candidates) -> Candidates:
        """``candidates`` less those the imagination would no longer offer for the tipping
        stops so far: the ban ball, then the tip risk (imagination.tip_risk_share). The
        fallback is the learner's offer from before; stops since then must still count
        (a lost learner hears of none)."""
        c = self.config.imagination
        tipped = np.array(self.algorithm.tipped).reshape(-1, GENOTYPE_DIM)
        candidates = candidates.away_from(tipped, c.tip_ban_radius)
        executed = np.array(self.algorithm.executed).reshape(-1, GENOTYPE_DIM)
        return candidates.less_risky(executed, tipped, c.tip_risk_share, c.tip_risk_neighbours)

    # -- what the executor calls -----------------------------------------------------------

    @property
    def usable(self) -> bool:
        """True when jobs can be given (a learner is, or will be, there)."""
        return self.state is not LearnerState.LOST

    def prefetch_lead_s(self) -> float:
        """How long before a controller ends to ask for the next shortlist: the modelled
        cost of a selection, scaled, and two control ticks; on the wall clock at least the
        slowest of the last 20 shortlists took (one may wait behind a slice on the learner)."""
        lead = self._scale * selection_cost_s(self.config)
        if not self.simulated:
            recent = self.stats.round_trips_s.get("shortlist", [])[-20:]
            lead = max([lead, *recent])
        return lead + 2.0 / self.config.robot.control_hz

    def prefetch(self, context: Context, running: np.ndarray) -> None:
        """Ask for the BSP's shortlist from ``context`` now, while the ``running``
        controller ends: the next :meth:`select` then only makes the final choice, with
        the robot's actual pose and no model (the robot need not stand while it waits)."""
        self._prefetched = None
        if not (self.usable and self.algorithm.model_ready):
            return
        job = proto.ShortlistJob(pose=pose_message(context.pose), state=context.state.tolist())
        entry = self._issue(job, _SERVICE, selection_cost_s(self.config))
        self._prefetched = (entry, np.asarray(running).copy(), self.algorithm.model_version)

    async def _from_prefetch(self, context: Context) -> Selection | None:
        """The final choice among the prefetched shortlist (None: none to use)."""
        prefetched, self._prefetched = self._prefetched, None
        if prefetched is None or not self.usable:
            return None
        entry, running, version = prefetched
        try:
            delivered = await entry.future
        except LearnerLostError:
            return None
        outcome = delivered.outcome
        if (
            not isinstance(outcome, proto.ShortlistOutcome)
            or version != self.algorithm.model_version
        ):
            return None  # a new model since: its candidates are not these
        if outcome.offered == 0:
            return Selection(offered=0, safe=0)
        pool = candidates_from_block(outcome.shortlist).without(running)
        if len(pool) == 0:
            return None
        self.stats.selections += 1
        novelty = self.algorithm.archive.novelty
        if outcome.archive_descriptors_m is not None:  # a fleet's: the shared archive's
            elites = np.array(outcome.archive_descriptors_m).reshape(-1, 2)
            k = self.config.archive.k
            novelty = lambda descriptors: knn_novelty(elites, descriptors, k)  # noqa: E731
        selection = select_candidate(self.config, context.pose, pool, novelty=novelty)
        predicted = selection.predicted_descriptor
        if outcome.archive_descriptors_m is not None and predicted is not None:
            # A fleet's learner: the other robots' choices count this pick until its tell.
            pick = proto.PickJob(predicted_descriptor_m=tuple(predicted.tolist()))
            self._issue(pick, _NONE, None, timed=False)
        return dataclasses.replace(selection, offered=outcome.offered)

    async def select(self, context: Context, purpose: Purpose) -> Selection | None:
        """The BSP's pick from ``context`` (the learner's; without one, from the last
        candidates it sent); None when there is nothing to pick from."""
        if purpose == "explore":
            selection = await self._from_prefetch(context)
            if selection is not None:
                return selection
        self._prefetched = None
        if self.usable:
            job = proto.SelectJob(
                purpose=purpose, pose=pose_message(context.pose), state=context.state.tolist()
            )
            entry = self._issue(job, _SERVICE, selection_cost_s(self.config))
            try:
                delivered = await entry.future
            except LearnerLostError:
                pass
            else:
                self.stats.selections += 1
                return selection_from_outcome(delivered.outcome)
        if len(self._stale) == 0:
            return None
        self.stats.fallback_selections += 1
        selection = select_candidate(
            self.config, context.pose, self._stale, novelty=self.algorithm.archive.novelty,
            purpose=purpose,
        )  # fmt: skip
        return dataclasses.replace(selection, stale=True)

    async def predicted_tipping(self, context: Context, genotypes: np.ndarray) -> np.ndarray | None:
        """Which of ``genotypes`` (m, 24) the learner's model predicts would tip the robot
        from ``context``'s state: (m,) bool; None without a learner (or a model) to ask,
        or if it is lost meanwhile."""
        if not (self.usable and self.algorithm.model_ready):
            return None
        job = proto.TipCheckJob(
            state=context.state.tolist(), genotypes=np.asarray(genotypes).tolist()
        )
        entry = self._issue(job, _SERVICE, tip_check_cost_s(self.config, len(genotypes)))
        try:
            delivered = await entry.future
        except LearnerLostError:
            return None
        outcome = delivered.outcome
        if not isinstance(outcome, proto.TipCheckOutcome) or len(outcome.tipping) != len(genotypes):
            return None
        return np.array(outcome.tipping, dtype=bool)

    def told(self, plan: Plan, episode: int, *, tipped: bool = False) -> None:
        """A judged execution (or, ``tipped``, one stopped for tipping the robot): the
        archive's change and the executed genotype to the learner."""
        self._stale = self._stale.without(plan.genotype)
        if tipped:
            # Only a stop can raise a candidate's tip risk: a judged execution adds a
            # non-tipper, which can only push a tipper out of the nearest.
            self._stale = self._without_tippers(self._stale)
        self._allowance = self.config.imagination.batches_per_evaluation
        self._wake.set()
        if not self.usable:
            return
        delta = self._tracker.delta(self.algorithm.archive)
        job = proto.TellJob(
            episode=episode, genotype=np.asarray(plan.genotype).tolist(),
            candidate_id=plan.candidate_id, archive=delta_message(delta),
            time_s=self._loop.time() if self._loop is not None else None, tipped=tipped,
        )  # fmt: skip
        self._issue(job, _NONE, None, timed=False)

    async def snapshot(self) -> None:
        """Bring :attr:`RFQD.snapshot` up to date from the learner (before a checkpoint)."""
        a = self.algorithm
        if not (self.usable and a.model_ready):
            return
        entry = self._issue(proto.SnapshotJob(), _SERVICE, unit_cost_s(self.config),
                            blob=topics.LEARNER_STATE_TOPIC)  # fmt: skip
        try:
            delivered = await entry.future
        except LearnerLostError:
            return
        tagged = delivered.blob
        snapshot = a.snapshot
        if tagged is None or snapshot is None:
            return
        if tagged.model_version != snapshot.model_version:
            if tagged.data is None:  # imagination of a model that is not ours: keep ours
                return
            # A fleet's learner: another robot adopted a newer shared model since ours; it
            # is live for us too, and its weights came with the state.
            a.model_adopted(tagged.model_version, a.trained_at)
            a.snapshot = LearningSnapshot(tagged.model_version, tagged.data, tagged.tree)
            return
        a.snapshot = LearningSnapshot(snapshot.model_version, snapshot.weights, tagged.tree)

    # -- the schedule ----------------------------------------------------------------------

    def _training_wanted(self) -> bool:
        return (
            self.usable and self._training is None and self._trained is None
            and self.algorithm.training_due() and len(self.buffer) >= 2
            and self._reference_state() is not None
        )  # fmt: skip

    def _start_training(self) -> _Job:
        a = self.algorithm
        job = proto.TrainJob(
            seed=a.next_training_seed() % (2**63), trained_at=a.evaluations,
            episodes=self._episodes(), first_row=self.buffer.first_row, rows=len(self.buffer),
        )  # fmt: skip
        entry = self._issue(job, _TRAINING, None, blob=topics.LEARNER_WEIGHTS_TOPIC)
        self._training = entry

        def done(future: asyncio.Future) -> None:
            if self._training is entry:
                self._training = None
            if future.cancelled() or future.exception() is not None:
                return
            delivered = future.result()
            outcome = delivered.outcome
            if isinstance(outcome, proto.TrainOutcome) and delivered.blob is not None:
                self.stats.trainings += 1
                self._trained = (outcome, delivered.blob.data or b"")
            self._wake.set()

        entry.future.add_done_callback(done)
        return entry

    async def _adopt(self) -> None:
        """Make the delivered model live (an imagination-track job), then announce it."""
        assert self._trained is not None
        outcome, weights = self._trained
        self._trained = None
        reference = self._reference_state()
        assert reference is not None
        job = proto.AdoptJob(version=outcome.version, reference_state=reference.tolist())
        try:
            await self._issue(job, _IMAGINATION, unit_cost_s(self.config)).future
        except LearnerLostError:
            return
        a = self.algorithm
        a.model_adopted(outcome.version, outcome.trained_at)
        a.snapshot = LearningSnapshot(outcome.version, weights, None)
        self._publish_model(outcome, weights)
        self._on_trained(outcome)

    def _publish_model(self, outcome: proto.TrainOutcome, weights: bytes) -> None:
        compact = compact_weights(weights)
        self.bus.publish(
            msg.ModelMessage(
                version=outcome.version, transitions=outcome.transitions, epochs=outcome.epochs,
                train_nll=outcome.train_nll, holdout_nll=outcome.holdout_nll,
                holdout_nll_before=outcome.holdout_nll_before, holdout_mse=outcome.holdout_mse,
                duration_s=outcome.duration_s, weights_bytes=len(compact),
            )
        )  # fmt: skip
        self.bus.publish_bytes(topics.WEIGHTS_TOPIC, compact)

    async def _imagine(self) -> proto.CommitOutcome | None:
        """One slice: proposed and rolled out, then judged at its simulated end."""
        try:
            sliced = self._issue(proto.ImagineJob(), _IMAGINATION, slice_cost_s(self.config))
            await sliced.future
            commit = proto.CommitJob(slice_seq=sliced.seq)
            committed = await self._issue(commit, _IMAGINATION, unit_cost_s(self.config)).future
        except LearnerLostError:
            return None
        outcome = committed.outcome
        if not isinstance(outcome, proto.CommitOutcome):
            return None
        self.stats.slices += 1
        self.stats.imagined_evaluations = outcome.imagined_evaluations
        self.candidates_offered = outcome.candidates
        self._on_imagined(outcome)
        return outcome

    def has_work(self) -> bool:
        """True when :meth:`between_executions` would do something (sequential)."""
        imagining = (
            self.usable and self.algorithm.model_ready
            and self.config.imagination.batches_per_evaluation > 0
        )  # fmt: skip
        return self._training_wanted() or self._trained is not None or imagining

    async def between_executions(self) -> None:
        """The sequential schedule: retrain when due, then the evaluation's slices."""
        if self._training_wanted():
            try:
                await self._start_training().future
            except LearnerLostError:
                return
        if self._trained is not None:
            await self._adopt()
        if self.algorithm.model_ready:
            for _ in range(self.config.imagination.batches_per_evaluation):
                if not self.usable or await self._imagine() is None:
                    break

    async def run(self) -> None:
        """The concurrent schedule (module docstring); cancelled with the session."""
        while True:
            if self._training_wanted():
                self._start_training()
            if self._trained is not None and self.usable:
                await self._adopt()
                continue
            if self.usable and self.algorithm.model_ready and self._allowance > 0:
                self._allowance -= 1
                if await self._imagine() is not None:
                    continue
            self._wake.clear()
            await self._wake.wait()

    def wake(self) -> None:
        """Something changed that the schedule may act on: a context, new transitions (a
        preempted execution's)."""
        self._wake.set()

    @property
    def activity(self) -> str:
        """What the learner is doing now, as the daemon sees it."""
        busy = {j.track for j in self._jobs.values()}
        if _TRAINING in busy and _IMAGINATION in busy:
            return "training and imagining"
        if _TRAINING in busy:
            return "training"
        if _IMAGINATION in busy:
            return "imagining"
        return "idle"


def _local_overrides(config: ExperimentConfig) -> list[tuple[str, object]]:
    return [("model.device", config.model.device), ("model.threads", config.model.threads)]


def _client_bus(config: ExperimentConfig, endpoints: tuple[str, ...]) -> Any:
    import dataclasses

    # Beside a daemon that is a router's client, the learner is one too (peers connected to
    # one peer do not relay to each other); else a peer of its daemon.
    mode = "client" if config.bus.mode == "client" else "peer"
    return dataclasses.replace(config.bus, mode=mode, listen=(), connect=endpoints)
