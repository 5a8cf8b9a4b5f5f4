"""QD in imagination: an archive evolved on the model's predictions instead of the robot.

The imagined archive follows the same rules as the real one (an
:class:`~rfqd_rt.archive.UnstructuredArchive` with the same l, k, eps) and the same
variation (Iso+LineDD), but its fitness and descriptors are the model's predictions from
a *reference start state*, the robot's state when the imagination was last re-synced. Each
entry also keeps its predicted heading change and disagreement (the archive's extras,
:data:`rfqd_rt.qd.IMAGINED_EXTRAS`).

Work is done in bounded slices, one batched rollout per :meth:`ImaginedQD.step`:

1. genotypes waiting to be (re)predicted go first: after :meth:`resync` (a new model or a
   new reference state) these are every real elite and every imagined entry, so the
   imagined archive is rebuilt on the newest model;
2. otherwise ``batch_size`` Iso+LineDD offspring of two imagined elites.

Executed genotypes stay in the imagined archive as parents, marked *executed*, and are
no longer offered as candidates: the BSP picks among what the robot has not tried.

A genotype the watchdog stopped for tipping the robot is marked *tipped*
(:meth:`ImaginedQD.mark_tipped`): no genotype within ``tip_ban_radius`` of it (Euclidean,
genes in [0, 1]) is offered or kept in the imagined archive any more: the model had
predicted it safe, and it predicts its close relatives safe too (docs/decisions/tip-ban.md).
With ``tip_risk_share`` no candidate is offered whose ``tip_risk_neighbours`` nearest
executed genotypes hold that share of tippers or more (:func:`tip_risk`; off,
docs/decisions/tip-risk.md).
"""

# Long module: the imagined archive's slices, bans and risk memo share one state.

from __future__ import annotations

import copy
import dataclasses
import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rfqd_rt.archive import AddStatus, UnstructuredArchive
from rfqd_rt.variation import iso_line_dd

if TYPE_CHECKING:  # torch: only where a model runs (Candidates need none)
    from rfqd_rt.model import ProbabilisticEnsemble, Rollout

__all__ = [
    "Candidates",
    "ImaginedQD",
    "RiskMemo",
    "near_any",
    "predicted_tipping",
    "tip_risk",
    "too_risky",
]

# Added to the ids of the candidates offered from before a resync (see ImaginedQD.candidates).
_PREVIOUS_IDS = 1 << 40


@dataclass(frozen=True, slots=True)
class Candidates:
    """Imagined elites not yet executed, with their predictions."""

    ids: np.ndarray  # (n,) ids in the imagined archive
    genotypes: np.ndarray  # (n, 24)
    descriptors: np.ndarray  # (n, 2) predicted displacement in the start frame (m)
    fitness: np.ndarray  # (n,)
    heading_change: np.ndarray  # (n,) predicted (rad)
    disagreement: np.ndarray  # (n,) (m)
    # (n,) the predictive spread of the end point (m): the shortlist re-predicted from the
    # robot's state has it (rfqd_rt.model's module docstring), imagined candidates do not.
    predicted_std: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, positions: np.ndarray) -> Candidates:
        """The candidates at ``positions`` (copies)."""
        std = self.predicted_std
        return Candidates(
            ids=self.ids[positions].copy(), genotypes=self.genotypes[positions].copy(),
            descriptors=self.descriptors[positions].copy(), fitness=self.fitness[positions].copy(),
            heading_change=self.heading_change[positions].copy(),
            disagreement=self.disagreement[positions].copy(),
            predicted_std=None if std is None else std[positions].copy(),
        )  # fmt: skip

    def without(self, genotype: np.ndarray) -> Candidates:
        """These candidates less any whose genotype equals ``genotype``."""
        keep = ~np.all(self.genotypes == np.asarray(genotype), axis=1)
        return self.take(np.flatnonzero(keep))

    def away_from(self, banned: np.ndarray, radius: float) -> Candidates:
        """These candidates less any within ``radius`` of a genotype of ``banned`` (m, 24)."""
        return self.take(np.flatnonzero(~near_any(self.genotypes, banned, radius)))

    def less_risky(
        self, executed: np.ndarray, tipped: np.ndarray, share: float, neighbours: int
    ) -> Candidates:
        """These candidates less any :func:`too_risky` against ``executed`` and ``tipped``."""
        risky = too_risky(self.genotypes, executed, tipped, share, neighbours)
        return self.take(np.flatnonzero(~risky))


def near_any(genotypes: np.ndarray, banned: np.ndarray, radius: float) -> np.ndarray:
    """(n,) bool: the genotype (n, 24) is within ``radius`` (Euclidean) of one of ``banned``
    (m, 24); all False when ``radius`` is 0 or nothing is banned."""
    genotypes = np.asarray(genotypes, dtype=np.float64)
    banned = np.asarray(banned, dtype=np.float64).reshape(-1, genotypes.shape[-1])
    if radius <= 0 or len(banned) == 0 or len(genotypes) == 0:
        return np.zeros(len(genotypes), dtype=bool)
    return _squared_distances(genotypes, banned).min(axis=1) < radius * radius


def _squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) squared Euclidean distances between the rows of ``a`` (n, d) and ``b`` (m, d).

    |a - b|^2 expanded: an (n, m) matrix, not the (n, m, d) differences (a 2-hour run has
    thousands of imagined elites and some thousand executed genotypes)."""
    return (
        np.einsum("nd,nd->n", a, a)[:, None] + np.einsum("md,md->m", b, b)[None, :] - 2.0 * a @ b.T
    )


def tip_risk(
    genotypes: np.ndarray, executed: np.ndarray, tipped: np.ndarray, neighbours: int
) -> np.ndarray:
    """The share of tippers among each genotype's nearest executed genotypes.

    Args:
        genotypes: (n, 24) the genotypes to judge.
        executed: (m, 24) the genotypes the robot ran (repeats count once).
        tipped: (t, 24) those of them the watchdog stopped for tipping the robot.
        neighbours: how many nearest executed genotypes (Euclidean) to count over.

    Returns:
        (n,) in [0, 1]; all 0 while fewer than ``neighbours`` distinct genotypes were run.

    Raises:
        ValueError: ``neighbours`` < 1.
    """
    if neighbours < 1:
        raise ValueError(f"neighbours = {neighbours!r}: must be >= 1")
    genotypes = np.asarray(genotypes, dtype=np.float64)
    dim = genotypes.shape[-1]
    executed = np.unique(np.asarray(executed, dtype=np.float64).reshape(-1, dim), axis=0)
    if len(executed) < neighbours or len(genotypes) == 0:
        return np.zeros(len(genotypes))
    tippers = {row.tobytes() for row in np.asarray(tipped, dtype=np.float64).reshape(-1, dim)}
    is_tipper = np.array([row.tobytes() in tippers for row in executed])
    squared = _squared_distances(genotypes, executed)
    nearest = np.argpartition(squared, neighbours - 1, axis=1)[:, :neighbours]
    return is_tipper[nearest].mean(axis=1)


def too_risky(
    genotypes: np.ndarray, executed: np.ndarray, tipped: np.ndarray, share: float, neighbours: int
) -> np.ndarray:
    """(n,) bool: the :func:`tip_risk` of each genotype (n, 24) is ``share`` or more; all
    False when ``share`` is 0 (the rule off). The one test both the imagination's candidates
    and a daemon's fallback candidates (its learner lost) pass through."""
    if share <= 0 or len(genotypes) == 0:
        return np.zeros(len(genotypes), dtype=bool)
    return tip_risk(genotypes, executed, tipped, neighbours) >= share - 1e-9  # 5/10 is 0.5


class RiskMemo:
    """:func:`too_risky` per genotype, remembered until the executed or tipped genotypes
    change (:meth:`forget`): between two executions the candidates are asked for at every
    imagination commit, every shortlist and every fallback offer, and most of them are the
    same imagined elites each time.

    Why: on seed 3's 2-hour tip-risk cell's checkpoint (836 imagined elites, 1,535 executed
    genotypes) ``candidates()`` took 74 ms with the rule on, against 14 ms off, and a
    learner asks about seven times per execution (about four commits of 256 imagined
    evaluations, the shortlist twice, a fallback offer every eighth commit). Replaying one
    execution's asks on that checkpoint (four slices landing, then the shortlist's two):
    592 ms per execution without the memo, 212 ms with it (the rule off: about 85 ms).
    """

    def __init__(self) -> None:
        self._known: dict[bytes, bool] = {}
        self._rule: tuple[float, int] | None = None  # the (share, neighbours) answered

    def forget(self) -> None:
        """The executed or tipped genotypes changed: every remembered answer is stale."""
        self._known.clear()

    def risky(
        self, genotypes: np.ndarray, judge: Callable[[np.ndarray], np.ndarray],
        rule: tuple[float, int],
    ) -> np.ndarray:  # fmt: skip
        """(n,) bool for genotypes (n, 24): remembered answers, and ``judge`` (the
        :func:`too_risky` of a batch under ``rule``, its share and neighbours) asked once
        about the rest. Answers of another rule are forgotten first.

        Only the asked genotypes' answers are kept once the memo outgrows them fourfold, so
        that a learner imagining for long without an execution does not grow it for ever.
        """
        if rule != self._rule:
            self.forget()
            self._rule = rule
        genotypes = np.ascontiguousarray(genotypes, dtype=np.float64)
        keys = [row.tobytes() for row in genotypes]
        unknown = [i for i, key in enumerate(keys) if key not in self._known]
        if unknown:
            answers = judge(genotypes[unknown])
            self._known.update((keys[i], bool(a)) for i, a in zip(unknown, answers, strict=True))
        result = np.array([self._known[key] for key in keys], dtype=bool)
        if len(self._known) > 4 * len(keys) + 1024:
            self._known = {key: self._known[key] for key in keys}
        return result

    def __len__(self) -> int:
        return len(self._known)


def predicted_tipping(rollout: Rollout, max_tilt_rad: float) -> np.ndarray:
    """(n,) bool: the rollout predicts a tilt past ``max_tilt_rad`` (a fall in the making)."""
    if rollout.max_tilt_rad is None or math.isinf(max_tilt_rad):
        return np.zeros(len(rollout.fitness), dtype=bool)
    return np.asarray(rollout.max_tilt_rad) > max_tilt_rad


class ImaginedQD:
    """The imagined archive and its bounded-work evolution (see the module docstring)."""

    def __init__(
        self,
        *,
        archive: UnstructuredArchive,
        model: ProbabilisticEnsemble,
        rng: np.random.Generator,
        batch_size: int = 256,
        sigma_iso: float = 0.01,
        sigma_line: float = 0.2,
        max_tilt_rad: float = math.inf,
        tip_ban_radius: float = 0.0,
        tip_risk_share: float = 0.0,
        tip_risk_neighbours: int = 10,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size = {batch_size!r}: must be >= 1")
        if tip_ban_radius < 0:
            raise ValueError(f"tip_ban_radius = {tip_ban_radius!r}: must be >= 0")
        if not 0 <= tip_risk_share <= 1:
            raise ValueError(f"tip_risk_share = {tip_risk_share!r}: must be in [0, 1]")
        if tip_risk_neighbours < 1:
            raise ValueError(f"tip_risk_neighbours = {tip_risk_neighbours!r}: must be >= 1")
        self.archive = archive
        self.model = model
        self._rng = rng
        self.batch_size = batch_size
        self.sigma_iso = sigma_iso
        self.sigma_line = sigma_line
        self._empty_params = archive.state()["params"]
        self._pending: deque[np.ndarray] = deque()
        self._executed: set[int] = set()
        self._executed_genotypes: list[np.ndarray] = []
        self._previous: Candidates | None = None  # the archive before the last resync's
        self.reference_state: np.ndarray | None = None
        self.model_version = -1
        self.imagined_evaluations = 0
        # Offspring the model predicts will tilt past this (rad) never become candidates.
        self.max_tilt_rad = max_tilt_rad
        self.rejected_for_tipping = 0  # offspring rejected so
        # Genotypes the robot ran that tipped it; none within tip_ban_radius is kept.
        self.tip_ban_radius = tip_ban_radius
        self._tipped_genotypes = np.empty((0, archive.genotype_dim))
        self.rejected_near_tipped = 0  # offspring rejected for that
        # Candidates among whose nearest executed genotypes tippers are this common are
        # not offered (0: off).
        self.tip_risk_share = tip_risk_share
        self.tip_risk_neighbours = tip_risk_neighbours
        self._risk = RiskMemo()

    # -- syncing -------------------------------------------------------------------------------

    def resync(self, real_archive: UnstructuredArchive, reference_state: np.ndarray) -> None:
        """Rebuild on the current model from ``reference_state``: queue every real elite and
        every imagined entry for prediction, and empty the imagined archive."""
        queued = list(real_archive.genotypes) + list(self.archive.genotypes)
        # Until the rebuilt archive holds something, the previous one still answers
        # candidates() (its predictions are a model older, better than none).
        if len(self.archive) > 0:
            previous = self.candidates()
            # Their ids must not name entries of the new archive (whose ids start at 0).
            self._previous = dataclasses.replace(previous, ids=previous.ids + _PREVIOUS_IDS)
        self.archive = UnstructuredArchive(**self._empty_params)
        self._pending = deque(np.array(g) for g in queued)
        self._executed.clear()
        self.reference_state = np.asarray(reference_state, dtype=np.float64).copy()
        self.model_version = self.model.version

    def mark_executed(self, genotype: np.ndarray, candidate_id: int | None = None) -> None:
        """The robot ran ``genotype``: never offer it again (it stays a parent). Without a
        ``candidate_id``, every imagined entry with that genotype is marked."""
        g = np.asarray(genotype, dtype=np.float64)
        self._executed_genotypes.append(g.copy())
        self._risk.forget()
        if candidate_id is not None:
            self._executed.add(int(candidate_id))
        elif len(self.archive) > 0:
            same = np.all(self.archive.genotypes == g, axis=1)
            self._executed.update(int(i) for i in self.archive.ids[same])

    def mark_tipped(self, genotype: np.ndarray, candidate_id: int | None = None) -> None:
        """The robot ran ``genotype`` and it tipped the robot (the watchdog stopped it):
        neither it nor any genotype within ``tip_ban_radius`` of it is offered again, and
        no offspring that near is kept."""
        self.mark_executed(genotype, candidate_id)
        g = np.asarray(genotype, dtype=np.float64).reshape(1, -1)
        self._tipped_genotypes = np.concatenate([self._tipped_genotypes, g])
        self._risk.forget()

    @property
    def executed_genotypes(self) -> np.ndarray:
        """(n, 24) the genotypes marked executed (tipped ones too), in order (copies)."""
        return np.array(self._executed_genotypes).reshape(-1, self.archive.genotype_dim)

    @property
    def tipped_genotypes(self) -> np.ndarray:
        """(m, 24) the genotypes marked tipped (copies)."""
        return self._tipped_genotypes.copy()

    @property
    def pending(self) -> int:
        return len(self._pending)

    # -- work ----------------------------------------------------------------------------------

    def step(self) -> int:
        """One batched rollout (bounded work); returns how many entries it kept."""
        genotypes = self.propose()
        if genotypes is None:
            return 0
        return self.insert(genotypes, self.model.rollout(self.reference_state, genotypes))

    # step() in two halves, so a concurrent caller can roll out without holding a lock:
    # propose (cheap, reads the archive), rollout (the work, reads only the model), insert
    # (cheap, writes the archive).

    def propose(self) -> np.ndarray | None:
        """The next batch to imagine: queued genotypes, else offspring; None if neither."""
        if self.reference_state is None or not self.model.trained:
            raise RuntimeError("imagination needs a trained model and a resync() first")
        if self._pending:
            count = min(self.batch_size, len(self._pending))
            return np.stack([self._pending.popleft() for _ in range(count)])
        if len(self.archive) > 0:
            parents = self.archive.sample(2 * self.batch_size, self._rng).reshape(2, -1)
            g = self.archive.genotypes
            return iso_line_dd(
                g[parents[0]], g[parents[1]], self._rng,
                sigma_iso=self.sigma_iso, sigma_line=self.sigma_line,
            )  # fmt: skip
        return None

    def insert(self, genotypes: np.ndarray, rollout: Rollout) -> int:
        """Judge a rolled-out batch into the imagined archive; returns how many it kept."""
        self.imagined_evaluations += len(genotypes)
        kept = 0
        executed = self._executed_lookup()
        extras = np.stack([rollout.heading_change, rollout.disagreement], axis=1)
        tipping = predicted_tipping(rollout, self.max_tilt_rad)
        self.rejected_for_tipping += int(tipping.sum())
        near_tipped = near_any(genotypes, self._tipped_genotypes, self.tip_ban_radius)
        self.rejected_near_tipped += int((near_tipped & ~tipping).sum())
        for i, genotype in enumerate(genotypes):
            if tipping[i] or near_tipped[i]:
                continue
            result = self.archive.add(
                genotype, float(rollout.fitness[i]), rollout.descriptors[i], extras[i]
            )
            if result.status is AddStatus.REJECTED:
                continue
            kept += 1
            self._previous = None
            if result.replaced_id is not None:
                self._executed.discard(result.replaced_id)
            if executed is not None and np.any(np.all(executed == genotype, axis=1)):
                self._executed.add(result.id)
        return kept

    def _executed_lookup(self) -> np.ndarray | None:
        if not self._executed_genotypes:
            return None
        return np.stack(self._executed_genotypes)

    # -- state ---------------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """Everything but the model (saved by the caller): arrays and plain values."""
        dim = self.archive.genotype_dim
        return {
            "archive": self.archive.state(),
            "rng": copy.deepcopy(self._rng.bit_generator.state),
            "pending": np.array(list(self._pending)).reshape(-1, dim),
            "executed_ids": np.array(sorted(self._executed), dtype=np.int64),
            "executed_genotypes": np.array(self._executed_genotypes).reshape(-1, dim),
            "tipped_genotypes": self._tipped_genotypes.copy(),
            "reference_state": (
                np.empty(0) if self.reference_state is None else self.reference_state.copy()
            ),
            "model_version": self.model_version,
            "imagined_evaluations": self.imagined_evaluations,
        }

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Continue from :meth:`state` (the model is restored separately, by the caller)."""
        archive = UnstructuredArchive.from_state(state["archive"])
        if archive.state()["params"] != self._empty_params:
            raise ValueError(
                "imagined archive: its parameters differ from this configuration's "
                f"({archive.state()['params']} vs {self._empty_params})"
            )
        self.archive = archive
        self._rng.bit_generator.state = copy.deepcopy(state["rng"])
        self._pending = deque(np.array(g) for g in np.asarray(state["pending"]))
        self._executed = {int(i) for i in np.asarray(state["executed_ids"])}
        self._executed_genotypes = [np.array(g) for g in np.asarray(state["executed_genotypes"])]
        self._risk.forget()
        # A checkpoint from before tipped genotypes were kept has none.
        tipped = state.get("tipped_genotypes", np.empty(0))
        self._tipped_genotypes = np.asarray(tipped, dtype=np.float64).reshape(
            -1, self.archive.genotype_dim
        )
        reference = np.asarray(state["reference_state"], dtype=np.float64)
        self.reference_state = reference.copy() if reference.size else None
        self.model_version = int(state["model_version"])
        self.imagined_evaluations = int(state["imagined_evaluations"])

    # -- candidates ----------------------------------------------------------------------------

    def _risky(self, genotypes: np.ndarray) -> np.ndarray:
        """(n,) bool: too many tippers among the nearest executed (``tip_risk_share``);
        each genotype judged once per execution (:class:`RiskMemo`)."""
        if self.tip_risk_share <= 0 or len(genotypes) == 0:
            return np.zeros(len(genotypes), dtype=bool)
        rule = (self.tip_risk_share, self.tip_risk_neighbours)

        def judge(batch: np.ndarray) -> np.ndarray:
            return too_risky(batch, self.executed_genotypes, self._tipped_genotypes, *rule)

        return self._risk.risky(genotypes, judge, rule)

    def candidates(self) -> Candidates:
        """Imagined elites the robot has not executed (right after a resync, before any
        slice landed, the previous archive's)."""
        if len(self.archive) == 0 and self._previous is not None:
            previous = self._previous
            for genotype in self._executed_genotypes[-len(previous) :]:
                previous = previous.without(genotype)
            previous = previous.away_from(self._tipped_genotypes, self.tip_ban_radius)
            return previous.take(np.flatnonzero(~self._risky(previous.genotypes)))
        ids = self.archive.ids
        offer = np.array([int(i) not in self._executed for i in ids], dtype=bool)
        offer &= ~near_any(self.archive.genotypes, self._tipped_genotypes, self.tip_ban_radius)
        offer[offer] = ~self._risky(self.archive.genotypes[offer])
        return Candidates(
            ids=ids[offer].copy(),
            genotypes=self.archive.genotypes[offer].copy(),
            descriptors=self.archive.descriptors[offer].copy(),
            fitness=self.archive.fitnesses[offer].copy(),
            heading_change=self.archive.extras[offer, 0].copy(),
            disagreement=self.archive.extras[offer, 1].copy(),
        )
