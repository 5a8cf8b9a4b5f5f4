"""What a learner serves from: the model side (:class:`LearnerCore`) and, for a fleet, the
share of one core among the nodes of all its robots (:class:`FleetShare`).

A single robot's learner node (:mod:`scheduler.learner.node`) makes a new core at every sync.
A fleet's learner keeps one core for every robot it serves (README, "A fleet learning one
repertoire"): one model, trained on every robot's transitions; one imagined archive; and the
fleet's *shared* real archive, which the learner owns and judges every robot's tells into,
in the order they arrive. Everything here is touched on the one imagination worker only,
except :meth:`FleetShare.with_other_robots` (the nodes' loop thread, where the buffers are).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from rfqd_rt import messages as msg
from rfqd_rt.archive import UnstructuredArchive
from rfqd_rt.archive_replica import ArchiveDelta, ArchiveReplica
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import GENOTYPE_DIM
from rfqd_rt.learning import ModelLearner
from rfqd_rt.qd import REAL_EXTRAS, make_archive
from rfqd_rt.transitions import Transitions
from scheduler.protocol import learner as proto
from scheduler.protocol.payloads import SyncPayload
from scheduler.runtime.bus import Bus

if TYPE_CHECKING:
    from replay.buffer import TransitionBuffer


class FleetMember(Protocol):
    """What a fleet's share needs of each robot's node: its buffer, and closing it."""

    @property
    def buffer(self) -> TransitionBuffer | None: ...

    def close(self) -> None: ...


__all__ = ["SHARED_SECTIONS", "FleetMember", "FleetShare", "LearnerCore", "judge_into"]


class LearnerCore:
    """The model side sessions are served from: the ensemble, the imagined archive and the
    real archive novelty is judged against (touched on the imagination worker only).

    A single robot's learner makes a new core at every sync, from the daemon's state, with a
    :class:`~rfqd_rt.archive_replica.ArchiveReplica` of the daemon's archive. A fleet's
    learner keeps one core for all its robots (:class:`FleetShare`): the first sync makes
    it, later ones (other robots, re-syncs) are merged into it, and its real archive is the
    fleet's *shared* archive, which the learner owns and judges every robot's tells into.
    """

    def __init__(self, config: ExperimentConfig, sync: SyncPayload, *, shared: bool) -> None:
        self.config = config
        self.shared = shared
        self.replica: ArchiveReplica | UnstructuredArchive
        if shared:
            self.replica = make_archive(config, REAL_EXTRAS)
            judge_into(self.replica, sync.archive)
        else:
            self.replica = ArchiveReplica.like(make_archive(config, REAL_EXTRAS))
            self.replica.apply(sync.archive)
        self.learner = ModelLearner(config, lambda: self.replica)
        self.learner.load(sync.weights, sync.imagination)
        self.mark_executed(sync.executed, sync.tipped)
        self.weights = sync.weights
        self.model_version = sync.model_version
        self.trained: dict[int, bytes] = {}
        self.commits = 0

    def mark_executed(self, executed: np.ndarray, tipped: np.ndarray) -> None:
        """Never offer these genotypes again (a sync's complete list of judged ones), nor
        anything near those that tipped the robot; each is marked once, however many syncs
        name it (a fleet's robots re-sync their whole lists into one core)."""
        # Marking by genotype also marks entries already imagined; what a snapshot the
        # learner loaded already holds is not marked twice.
        imagination = self.learner.imagination
        _mark_new(executed, imagination.executed_genotypes, self.learner.mark_executed)
        _mark_new(tipped, imagination.tipped_genotypes, self.learner.mark_tipped)

    def merge(self, config: ExperimentConfig, sync: SyncPayload) -> None:
        """A further robot's (or a re-synced robot's) state into the shared core: its
        archive judged into the shared one, its judged genotypes marked; the core's model
        stays (the robot's own is at most as new: every robot adopts the shared model)."""
        differing = [
            name for name in SHARED_SECTIONS
            if getattr(config, name) != getattr(self.config, name)
        ]  # fmt: skip
        if differing:
            raise ValueError(
                f"this robot's [{'], ['.join(differing)}] differ from the fleet's: a fleet "
                "learns one repertoire with one model, so these must be the same everywhere"
            )
        assert isinstance(self.replica, UnstructuredArchive)
        judge_into(self.replica, sync.archive)
        if self.weights is None and sync.weights is not None:  # the first with a model
            # Its imagination replaces the core's: the robots merged so far keep their marks.
            imagination = self.learner.imagination
            earlier = imagination.executed_genotypes, imagination.tipped_genotypes
            self.learner.load(sync.weights, sync.imagination)
            self.weights, self.model_version = sync.weights, sync.model_version
            self.mark_executed(*earlier)
        self.mark_executed(sync.executed, sync.tipped)


def _mark_new(
    genotypes: np.ndarray, marked: np.ndarray, mark: Callable[[np.ndarray, None], None]
) -> None:
    """``mark(g, None)`` each of ``genotypes`` (n, 24) not in ``marked`` (m, 24), once."""
    seen = {g.tobytes() for g in marked}
    for genotype in np.asarray(genotypes, dtype=np.float64).reshape(-1, GENOTYPE_DIM):
        if genotype.tobytes() not in seen:
            mark(genotype, None)
            seen.add(genotype.tobytes())


# What the robots of a fleet must agree on: the model, what it imagines, the archive's rules.
SHARED_SECTIONS = ("model", "imagination", "archive", "controller", "variation")


def judge_into(archive: UnstructuredArchive, delta: ArchiveDelta) -> None:
    """Judge ``delta``'s new or changed entries into ``archive`` (a fleet's shared archive),
    in their order, by the archive's own rules. Its removals are the sending robot's own
    archive's business: the shared archive decides its own."""
    for i in range(len(delta.ids)):
        archive.add(
            delta.genotypes[i], float(delta.fitnesses[i]), delta.descriptors[i], delta.extras[i]
        )


class FleetShare:
    """What the nodes of one fleet learner share: one core (:class:`LearnerCore`: one model, one
    imagined archive, the shared real archive), one worker per track, every robot's buffer.

    One node per robot serves that robot's protocol on its own ``rfqd/<robot>/`` keys
    (sessions, job numbers, syncs, results are per robot, as for a single robot); their jobs
    all go to the one imagination worker, in the order they arrive, so the shared archive
    and imagination see one sequence of changes. Every tell is judged into the shared archive
    in that order, and its state after it goes out on ``rfqd/<fleet>/fleet/archive``.

    Args:
        bus: the fleet's own bus (``rfqd/<fleet>/``), where the shared archive is published;
            None publishes nothing.
    """

    def __init__(self, bus: Bus | None = None) -> None:
        self.bus = bus
        self.imagine_pool = concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="imagination"
        )
        self.train_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="training")
        self.core: LearnerCore | None = None  # the imagination worker's
        self.nodes: list[FleetMember] = []
        self._evaluations: dict[str, int] = {}  # the imagination worker's
        self._in_flight: dict[str, np.ndarray] = {}  # robot -> its pick's predicted (2,)
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self) -> None:
        """On the running loop, before the nodes start."""
        self._loop = asyncio.get_running_loop()

    def close(self) -> None:
        for node in self.nodes:
            node.close()
        self.imagine_pool.shutdown(wait=False, cancel_futures=True)
        self.train_pool.shutdown(wait=False, cancel_futures=True)

    def with_other_robots(self, node: FleetMember, own: Transitions) -> Transitions:
        """``own`` (the rows a robot's retraining names) and every other robot's buffer:
        one model is trained on the whole fleet's experience (on the loop thread)."""
        parts = [own]
        for other in self.nodes:
            buffer = other.buffer
            if other is node or buffer is None or len(buffer) == 0:
                continue
            parts.append(buffer.rows(buffer.first_row, len(buffer))[0])
        if len(parts) == 1:
            return own
        return Transitions(
            np.concatenate([p.states for p in parts]), np.concatenate([p.actions for p in parts]),
            np.concatenate([p.next_states for p in parts]),
        )  # fmt: skip

    def picked(self, robot: str, predicted_descriptor: np.ndarray) -> int:
        """``robot`` started a controller predicted to end at ``predicted_descriptor``
        (imagination worker); returns how many picks are in flight."""
        self._in_flight[robot] = np.asarray(predicted_descriptor, dtype=np.float64).reshape(2)
        return len(self._in_flight)

    def novelty_elites(self, robot: str, archive: UnstructuredArchive) -> np.ndarray:
        """(m, 2): what ``robot``'s final choice ranks novelty against: the shared archive
        and the other robots' picks in flight (imagination worker).

        Robots choosing at the same time from one imagined archive would otherwise pick
        overlapping controllers: in ``bench/harnesses/fleet.py`` (3 seeds), at two robots' 143
        evaluations four robots had 0.66-0.90 of their QD score without this, 0.90-1.07
        with it, and a final QD score of 205 against 242."""
        others = [d for r, d in sorted(self._in_flight.items()) if r != robot]
        return np.concatenate([archive.descriptors, np.array(others).reshape(-1, 2)])

    def told(self, robot: str, job: proto.TellJob, archive: UnstructuredArchive) -> None:
        """A robot's execution was judged into the shared archive, or stopped for tipping
        the robot (``job.tipped``: not an evaluation; imagination worker)."""
        self._in_flight.pop(robot, None)
        if not job.tipped:
            self._evaluations[robot] = self._evaluations.get(robot, 0) + 1
        if self.bus is None or self._loop is None:
            return
        m = archive.metrics()
        message = proto.FleetArchiveMessage(
            robot=robot, episode=job.episode, robot_time_s=job.time_s,
            evaluations=sum(self._evaluations.values()), robots=dict(self._evaluations),
            size=m.size, coverage=m.coverage, qd_score=m.qd_score,
            max_fitness=msg.finite_or_none(m.max_fitness),
        )  # fmt: skip
        with contextlib.suppress(RuntimeError):  # the loop has closed: nobody to tell
            self._loop.call_soon_threadsafe(self.bus.publish, message)
