"""The model side of RF-QD: the ensemble, QD in imagination, and the BSP's ranking.

:class:`ModelLearner` holds what the learner node owns (see ``scheduler.learner.node``):
the probabilistic ensemble, the imagined archive, and the behaviour selection policy over
the imagined candidates. It reads the real archive through an :class:`ArchiveView`: the
real archive itself when everything runs in one process (``RFQD.ask`` in tests and
benches), the learner node's :class:`~rfqd_rt.archive_replica.ArchiveReplica` otherwise.
The real side (archive, recovery, counters) is :class:`rfqd_rt.algorithm.RFQD`.

A retraining is a pure job (:func:`run_training_job`): the weights to start from, the
transitions and a seed in, the new weights out, wherever it runs.

Selection (:func:`select_candidate`) is the BSP of the paper with two refinements measured
here: novelty is discounted by ``imagination.disagreement_penalty`` times the model's
disagreement, and the ``imagination.shortlist`` best safe candidates are rolled out again
from the robot's actual state before the final choice (the imagined predictions start from
the reference state of the last re-sync, and the most novel of them are the most extreme
predictions, where the model errs most; measured: +45 % QD score after 60 evaluations).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import GENOTYPE_DIM
from rfqd_rt.imagination import Candidates, ImaginedQD, predicted_tipping
from rfqd_rt.pose import Pose2D
from rfqd_rt.qd import IMAGINED_EXTRAS, make_archive
from rfqd_rt.seeding import rng_for
from rfqd_rt.selection import SelectionResult, select_behaviour
from rfqd_rt.transitions import TrainReport, Transitions

if TYPE_CHECKING:  # torch is imported where a model is made, not by the daemon's selection
    from rfqd_rt.model import Rollout

__all__ = [
    "ArchiveView",
    "ModelLearner",
    "Purpose",
    "Selection",
    "TrainingJob",
    "TrainingResult",
    "run_training_job",
    "select_candidate",
]

# What a selection is for: "explore" is the BSP's pick among safe candidates; "home" is the
# candidate predicted to end nearest the centre (recovery when no archive controller helps).
Purpose = Literal["explore", "home"]


class ArchiveView(Protocol):
    """What the model side reads of the real archive."""

    @property
    def genotypes(self) -> np.ndarray: ...

    @property
    def descriptors(self) -> np.ndarray: ...

    def __len__(self) -> int: ...

    def novelty(self, descriptors: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, slots=True)
class TrainingJob:
    """A retraining to run anywhere: the current weights, the data and a seed."""

    weights: bytes  # safetensors, with the optimiser state (warm start)
    transitions: Transitions
    seed: int
    trained_at: int  # evaluations done when the data was taken


@dataclass(frozen=True, slots=True)
class TrainingResult:
    weights: bytes
    report: TrainReport
    trained_at: int
    version: int


def run_training_job(
    config: ExperimentConfig,
    job: TrainingJob,
    *,
    on_epoch: Callable[[int, float], None] | None = None,
) -> TrainingResult:
    """Train a model restored from ``job`` (pure: any thread or process may run it)."""
    from rfqd_rt.model import ProbabilisticEnsemble

    model = ProbabilisticEnsemble(
        config.model, config.controller, control_hz=config.robot.control_hz, seed=job.seed
    )
    model.load_bytes(job.weights)
    report = model.train(job.transitions, np.random.default_rng(job.seed), on_epoch=on_epoch)
    return TrainingResult(
        weights=model.to_bytes(), report=report, trained_at=job.trained_at, version=model.version
    )


@dataclass(frozen=True, slots=True)
class Selection:
    """The BSP's answer for one state: the candidate it picked, if any was offered.

    ``is_safe`` is False when no candidate is predicted to stay inside the zone; the one
    given is then the least unsafe (the largest exploration parameter).
    """

    offered: int  # imagined candidates the robot has not executed
    safe: int  # of those (or of the re-predicted shortlist), predicted safe
    candidate_id: int | None = None
    genotype: np.ndarray | None = None  # (24,)
    predicted_descriptor: np.ndarray | None = None  # (2,) m
    predicted_fitness: float | None = None
    disagreement: float | None = None  # m
    predicted_std: float | None = None  # m: the predictive spread, when re-predicted
    exploration: float | None = None  # eps at the predicted end
    is_safe: bool = False
    stale: bool = False  # picked by the daemon from old candidates (its learner is lost)

    @property
    def chosen(self) -> bool:
        return self.candidate_id is not None


def _selected(
    candidates: Candidates, index: int, choice: SelectionResult, offered: int, *, is_safe: bool
) -> Selection:
    return Selection(
        offered=offered, safe=int(choice.safe.sum()), candidate_id=int(candidates.ids[index]),
        genotype=candidates.genotypes[index].copy(),
        predicted_descriptor=candidates.descriptors[index].copy(),
        predicted_fitness=float(candidates.fitness[index]),
        disagreement=float(candidates.disagreement[index]),
        predicted_std=(
            None if candidates.predicted_std is None else float(candidates.predicted_std[index])
        ),
        exploration=float(choice.exploration[index]), is_safe=is_safe,
    )  # fmt: skip


def select_candidate(
    config: ExperimentConfig,
    pose: Pose2D,
    candidates: Candidates,
    *,
    novelty: Callable[[np.ndarray], np.ndarray],
    purpose: Purpose = "explore",
    repredict: Callable[[np.ndarray], Candidates] | None = None,
) -> Selection:
    """The BSP over ``candidates`` from ``pose`` (module docstring).

    Args:
        pose: the robot's pose in the run frame.
        candidates: imagined candidates, predicted from the last re-sync's reference state.
        novelty: (m, 2) descriptors -> (m,) novelty w.r.t. the real archive.
        purpose: ``explore`` (the best safe candidate by ``imagination.priority``) or
            ``home`` (the one ending nearest the centre, safe or not).
        repredict: positions (s,) -> those candidates re-predicted from the robot's actual
            state (the shortlist); None skips that step (no model at hand).

    Returns:
        A :class:`Selection`; ``offered == 0`` and nothing chosen when there is no candidate.
    """
    offered = len(candidates)
    if offered == 0:
        return Selection(offered=0, safe=0)
    z, cfg = config.zones, config.imagination
    if purpose == "home":
        choice = select_behaviour(
            pose, candidates.descriptors, radius_m=z.exploration_radius_m, beta_m=z.beta_m,
            priority="safety",
        )  # fmt: skip
        i = int(np.argmax(choice.exploration))
        return _selected(candidates, i, choice, offered, is_safe=bool(choice.safe[i]))

    def discounted_novelty(c: Candidates) -> np.ndarray:
        return novelty(c.descriptors) - cfg.disagreement_penalty * c.disagreement

    def choose(c: Candidates) -> SelectionResult:
        return select_behaviour(
            pose, c.descriptors, radius_m=z.exploration_radius_m, beta_m=z.beta_m,
            priority=cfg.priority, novelty=discounted_novelty(c), disagreement=c.disagreement,
        )  # fmt: skip

    pool, choice = candidates, choose(candidates)
    if choice.index is not None and cfg.shortlist > 0 and repredict is not None:
        first = choice
        scores = {
            "novelty": discounted_novelty,
            "safety": lambda c: first.exploration,
            "disagreement": lambda c: c.disagreement,
        }
        score = scores[cfg.priority](candidates)
        ranked = np.argsort(-np.where(first.safe, score, -np.inf), kind="stable")
        short = ranked[: min(cfg.shortlist, int(first.safe.sum()))]
        pool = repredict(short)
        if len(pool) == 0:  # every shortlisted one now predicted to tip the robot
            return Selection(offered=offered, safe=0)
        choice = choose(pool)
    if choice.index is None:
        return _selected(pool, int(np.argmax(choice.exploration)), choice, offered, is_safe=False)
    return _selected(pool, choice.index, choice, offered, is_safe=True)


class ModelLearner:
    """The ensemble, the imagined archive and selection (module docstring).

    ``archive`` returns the current view of the real archive (a callable, since the real
    archive object can be replaced, e.g. on resume).
    """

    def __init__(self, config: ExperimentConfig, archive: Callable[[], ArchiveView]) -> None:
        self.config = config
        self._archive = archive
        seed = config.run.seed
        from rfqd_rt.model import ProbabilisticEnsemble

        self.model = ProbabilisticEnsemble(
            config.model, config.controller, control_hz=config.robot.control_hz, seed=seed
        )
        self.imagination = ImaginedQD(
            archive=make_archive(config, IMAGINED_EXTRAS), model=self.model,
            rng=rng_for(seed, "imagination"), batch_size=config.imagination.batch_size,
            sigma_iso=config.variation.sigma_iso, sigma_line=config.variation.sigma_line,
            max_tilt_rad=config.robot.fall_tilt_rad - config.imagination.tip_margin_rad,
            tip_ban_radius=config.imagination.tip_ban_radius,
            tip_risk_share=config.imagination.tip_risk_share,
            tip_risk_neighbours=config.imagination.tip_risk_neighbours,
        )  # fmt: skip

    @property
    def ready(self) -> bool:
        """True once a trained model has been adopted (imagination and selection work)."""
        return self.model.trained and self.imagination.reference_state is not None

    # -- models ----------------------------------------------------------------------------

    def training_job(self, transitions: Transitions, *, seed: int, trained_at: int) -> TrainingJob:
        """A retraining of the current model on ``transitions`` (see :func:`run_training_job`)."""
        return TrainingJob(
            weights=self.model.to_bytes(), transitions=transitions, seed=seed,
            trained_at=trained_at,
        )  # fmt: skip

    def adopt(self, weights: bytes, reference_state: np.ndarray) -> None:
        """Make ``weights`` the live model and re-sync imagination on it from
        ``reference_state`` (every real elite and imagined entry is queued to be re-predicted)."""
        self.model.load_bytes(weights)
        self.imagination.resync(self._archive(), reference_state)

    # -- imagination -----------------------------------------------------------------------

    def propose(self) -> np.ndarray | None:
        """The next slice's genotypes (None: nothing to imagine)."""
        return self.imagination.propose()

    def rollout(self, genotypes: np.ndarray) -> Rollout:
        """The slice's rollout from the reference state (reads only the model)."""
        assert self.imagination.reference_state is not None
        return self.model.rollout(self.imagination.reference_state, genotypes)

    def insert(self, genotypes: np.ndarray, rollout: Rollout) -> int:
        """Judge a rolled-out slice into the imagined archive; returns how many it kept."""
        return self.imagination.insert(genotypes, rollout)

    def imagine(self, batches: int = 1) -> int:
        """Up to ``batches`` slices in place; returns the imagined evaluations done."""
        if not self.ready:
            return 0
        before = self.imagination.imagined_evaluations
        for _ in range(batches):
            self.imagination.step()
        return self.imagination.imagined_evaluations - before

    def mark_executed(self, genotype: np.ndarray, candidate_id: int | None) -> None:
        self.imagination.mark_executed(genotype, candidate_id)

    def mark_tipped(self, genotype: np.ndarray, candidate_id: int | None) -> None:
        """``genotype`` tipped the robot: it and its close relatives are offered no more."""
        self.imagination.mark_tipped(genotype, candidate_id)

    # -- selection -------------------------------------------------------------------------

    def predicted_tipping(self, state: np.ndarray, genotypes: np.ndarray) -> np.ndarray:
        """Which of ``genotypes`` (m, 24) the model predicts would tip the robot from
        ``state`` (37,): (m,) bool, the BSP's test (a predicted tilt within
        ``imagination.tip_margin_rad`` of ``robot.fall_tilt_rad``); none without a model."""
        genotypes = np.asarray(genotypes, dtype=np.float64).reshape(-1, GENOTYPE_DIM)
        if not self.ready or len(genotypes) == 0:
            return np.zeros(len(genotypes), dtype=bool)
        rollout = self.model.rollout(np.asarray(state, dtype=np.float64), genotypes)
        return predicted_tipping(rollout, self.imagination.max_tilt_rad)

    def select(self, pose: Pose2D, state: np.ndarray, purpose: Purpose = "explore") -> Selection:
        """The BSP from the robot's ``pose`` (run frame) and full ``state`` (37,)."""
        candidates = self.imagination.candidates() if self.ready else _no_candidates()

        def repredict(positions: np.ndarray) -> Candidates:
            return self._repredicted(candidates, positions, state)

        return select_candidate(
            self.config, pose, candidates, novelty=self._archive().novelty, purpose=purpose,
            repredict=repredict,
        )  # fmt: skip

    def shortlist(self, pose: Pose2D, state: np.ndarray) -> Candidates:
        """The BSP's shortlist from ``pose`` and ``state``, re-predicted from ``state``: what
        the final choice is made among (:func:`select_candidate` without ``repredict``),
        which then needs no model. Without any safe candidate, the least unsafe ones as
        imagined (recovery will be chosen from them, or the least unsafe)."""
        candidates = self.imagination.candidates() if self.ready else _no_candidates()
        if len(candidates) == 0:
            return candidates
        z, cfg = self.config.zones, self.config.imagination
        novelty = self._archive().novelty(candidates.descriptors)
        penalty = cfg.disagreement_penalty
        choice = select_behaviour(
            pose, candidates.descriptors, radius_m=z.exploration_radius_m, beta_m=z.beta_m,
            priority=cfg.priority, novelty=novelty - penalty * candidates.disagreement,
            disagreement=candidates.disagreement,
        )  # fmt: skip
        size = max(cfg.shortlist, 1)
        if choice.index is None:
            return candidates.take(np.argsort(-choice.exploration, kind="stable")[:size])
        scores = {
            "novelty": novelty - penalty * candidates.disagreement,
            "safety": choice.exploration,
            "disagreement": candidates.disagreement,
        }
        ranked = np.argsort(-np.where(choice.safe, scores[cfg.priority], -np.inf), kind="stable")
        short = ranked[: min(size, int(choice.safe.sum()))]
        if cfg.shortlist == 0:
            return candidates.take(short)
        return self._repredicted(candidates, short, state)

    def _repredicted(
        self, candidates: Candidates, positions: np.ndarray, state: np.ndarray
    ) -> Candidates:
        """``candidates[positions]`` predicted again from ``state`` (37,), less those the
        model now predicts will tip the robot from there."""
        rollout = self.model.rollout(state, candidates.genotypes[positions], predictive=True)
        keep = ~predicted_tipping(rollout, self.imagination.max_tilt_rad)
        assert rollout.end_std_m is not None
        return Candidates(
            ids=candidates.ids[positions][keep], genotypes=candidates.genotypes[positions][keep],
            descriptors=rollout.descriptors[keep], fitness=rollout.fitness[keep],
            heading_change=rollout.heading_change[keep], disagreement=rollout.disagreement[keep],
            predicted_std=rollout.end_std_m[keep],
        )  # fmt: skip

    def fallback_candidates(self, limit: int) -> Candidates:
        """The ``limit`` candidates the BSP would rank first now (by discounted novelty): what
        a daemon keeps to select from if it loses its learner."""
        candidates = self.imagination.candidates() if self.ready else _no_candidates()
        if len(candidates) <= limit:
            return candidates
        penalty = self.config.imagination.disagreement_penalty
        score = self._archive().novelty(candidates.descriptors) - penalty * candidates.disagreement
        keep = np.sort(np.argsort(-score, kind="stable")[:limit])
        return candidates.take(keep)

    # -- state -----------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """The imagination's state (the model's weights are :meth:`weights`)."""
        return self.imagination.state()

    def weights(self) -> bytes:
        return self.model.to_bytes()

    def load(self, weights: bytes | None, imagination: Mapping[str, Any] | None) -> None:
        """Continue from saved ``weights`` and imagination state (either may be absent)."""
        if weights is not None:
            self.model.load_bytes(weights)
        if imagination is not None:
            self.imagination.load_state(imagination)


def _no_candidates() -> Candidates:
    empty = np.empty(0)
    return Candidates(
        ids=np.empty(0, dtype=np.int64), genotypes=np.empty((0, 24)),
        descriptors=np.empty((0, 2)), fitness=empty, heading_change=empty, disagreement=empty,
    )  # fmt: skip
