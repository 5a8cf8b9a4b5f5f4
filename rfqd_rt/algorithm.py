"""RF-QD and its ablations as one ask/tell object (the paper's four variants).

=============== =============== ========= ==================================================
variant         dynamics model  recovery  what it executes while exploring
=============== =============== ========= ==================================================
``rfqd``        yes             yes       the BSP's pick among imagined candidates
``no-da``       no              yes       Iso+LineDD offspring of the real archive
``no-recovery`` yes             no        the BSP's pick; the run ends outside the ring
``map-elites``  no              no        Iso+LineDD offspring of the real archive
``random``      no              no        uniform random controllers (no learning)
=============== =============== ========= ==================================================

All share the meta-parameters: ``qd.initial_random`` random controllers first, retraining
after every ``model.retrain_every`` real evaluations, the same archive and variation.

Per real evaluation the caller (the runtime) does::

    plan = algorithm.ask(context)          # which controller, in which mode, and why
    ... execute plan.genotype, measure ...
    report = algorithm.tell(plan, outcome) # archive verdict (or controller update)

and, for the model variants, ``train(...)`` when :meth:`training_due` and ``imagine()``
between evaluations (bounded work per call). Without recovery, or with the model not yet
trained, a model variant explores like MAP-Elites; when the BSP finds no safe candidate a
recovery variant runs one recovery controller, ``no-recovery`` the least unsafe candidate.
When no archive controller brings the robot nearer the centre, recovery tries a new one
(see :meth:`RFQD._new_homing_plan`).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rfqd_rt.archive import AddResult, ArchiveMetrics, UnstructuredArchive
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import GENOTYPE_DIM, validate_genotypes
from rfqd_rt.imagination import Candidates, ImaginedQD
from rfqd_rt.model import ProbabilisticEnsemble, TrainReport, Transitions
from rfqd_rt.pose import Pose2D
from rfqd_rt.qd import IMAGINED_EXTRAS, MapElites, RandomControllers, make_archive
from rfqd_rt.recovery import Mode, RecoveryPolicy, update_controller
from rfqd_rt.seeding import rng_for
from rfqd_rt.selection import SelectionResult, select_behaviour

__all__ = [
    "RFQD",
    "VARIANTS",
    "Context",
    "Outcome",
    "Plan",
    "TellReport",
    "TrainingJob",
    "TrainingResult",
    "VariantSpec",
    "run_training_job",
]


@dataclass(frozen=True, slots=True)
class VariantSpec:
    uses_model: bool
    uses_recovery: bool
    random_only: bool = False


VARIANTS: dict[str, VariantSpec] = {
    "rfqd": VariantSpec(uses_model=True, uses_recovery=True),
    "no-da": VariantSpec(uses_model=False, uses_recovery=True),
    "no-recovery": VariantSpec(uses_model=True, uses_recovery=False),
    "map-elites": VariantSpec(uses_model=False, uses_recovery=False),
    "random": VariantSpec(uses_model=False, uses_recovery=False, random_only=True),
}


@dataclass(frozen=True, slots=True)
class Context:
    """What the algorithm may know before choosing: the robot's pose and full state now."""

    pose: Pose2D  # run frame: the start of the run at the origin
    state: np.ndarray  # (37,), see rfqd_rt.state


@dataclass(frozen=True, slots=True)
class Plan:
    """One decision: which controller, in which mode, and why."""

    genotype: np.ndarray
    mode: Mode
    reason: str  # "random start", "variation", "bsp", "no safe candidate", "recovery", ...
    archive_id: int | None = None  # recovery: the real elite being executed
    candidate_id: int | None = None  # bsp: the imagined elite being executed
    predicted_descriptor: np.ndarray | None = None
    predicted_fitness: float | None = None
    disagreement: float | None = None
    exploration: float | None = None  # eps at the predicted end
    safe_candidates: int | None = None


@dataclass(frozen=True, slots=True)
class Outcome:
    """What one execution measured."""

    fitness: float
    descriptor: np.ndarray  # (2,) final (x, y) in the start frame (m)
    heading_change_rad: float  # final heading relative to the start heading


@dataclass(frozen=True, slots=True)
class TrainingJob:
    """A retraining to run elsewhere: the current weights, the data and a seed."""

    weights: bytes  # safetensors, with the optimiser state (warm start)
    transitions: Transitions
    seed: int
    trained_at: int  # evaluations done when the data was taken


@dataclass(frozen=True, slots=True)
class TrainingResult:
    weights: bytes
    report: TrainReport
    trained_at: int


def run_training_job(config: ExperimentConfig, job: TrainingJob) -> TrainingResult:
    """Train a model restored from ``job`` (pure: any thread or process may run it)."""
    model = ProbabilisticEnsemble(
        config.model, config.controller, control_hz=config.robot.control_hz, seed=job.seed
    )
    model.load_bytes(job.weights)
    report = model.train(job.transitions, np.random.default_rng(job.seed))
    return TrainingResult(weights=model.to_bytes(), report=report, trained_at=job.trained_at)


@dataclass(frozen=True, slots=True)
class TellReport:
    verdict: AddResult  # explore: the new controller's; recover: the updated controller's
    mode: Mode


class RFQD:
    """Reset-Free QD and its ablations; the variant is chosen by name (module docstring)."""

    def __init__(self, config: ExperimentConfig, *, variant: str | None = None) -> None:
        name = variant or config.run.variant
        if name not in VARIANTS:
            raise ValueError(f"variant {name!r}: must be one of {', '.join(VARIANTS)}")
        self.name = name
        self.spec = VARIANTS[name]
        self.config = config
        seed = config.run.seed
        self._train_rng = rng_for(seed, "training")
        # Exploration without the model, the real archive and the initial random phase are
        # the QD loop's; this class adds the model, the BSP and recovery around it.
        loop = RandomControllers if self.spec.random_only else MapElites
        self.qd: MapElites = loop.from_config(config, rng_for(seed, "algorithm"))
        self.recovery = RecoveryPolicy(
            exploration_radius_m=config.zones.exploration_radius_m,
            recovery_radius_m=config.zones.recovery_radius_m,
            beta_m=config.zones.beta_m,
        )
        self.model: ProbabilisticEnsemble | None = None
        self.imagination: ImaginedQD | None = None
        if self.spec.uses_model:
            self.model = ProbabilisticEnsemble(
                config.model, config.controller, control_hz=config.robot.control_hz, seed=seed
            )
            self.imagination = ImaginedQD(
                archive=make_archive(config, IMAGINED_EXTRAS), model=self.model,
                rng=rng_for(seed, "imagination"),
                batch_size=config.imagination.batch_size, sigma_iso=config.variation.sigma_iso,
                sigma_line=config.variation.sigma_line,
            )  # fmt: skip
        self.evaluations = 0
        self.trained_at = 0
        self.mode_counts = {mode: 0 for mode in Mode}

    @property
    def archive(self) -> UnstructuredArchive:
        """The real archive."""
        return self.qd.archive

    @property
    def in_random_start(self) -> bool:
        return self.qd.evaluations < self.config.qd.initial_random

    # -- model ---------------------------------------------------------------------------------

    def training_due(self) -> bool:
        """True when the model should be retrained before the next evaluation."""
        if not self.spec.uses_model or self.in_random_start:
            return False
        return (
            self.trained_at == 0
            or self.evaluations - self.trained_at >= self.config.model.retrain_every
        )

    def train(self, transitions: Transitions, reference_state: np.ndarray) -> TrainReport:
        """Retrain the model and re-sync the imagination on it (sequential schedule)."""
        if self.model is None or self.imagination is None:
            raise RuntimeError(f"variant {self.name!r} has no model")
        report = self.model.train(transitions, self._train_rng)
        self.trained_at = self.evaluations
        self.imagination.resync(self.archive, reference_state)
        return report

    # The concurrent schedule trains off the control path, in another process: the job
    # carries everything training needs (bytes and arrays only), and ask() keeps using the
    # current model until the result is adopted.

    def training_job(self, transitions: Transitions) -> TrainingJob:
        """What :func:`run_training_job` needs to retrain the model on ``transitions``."""
        if self.model is None:
            raise RuntimeError(f"variant {self.name!r} has no model")
        return TrainingJob(
            weights=self.model.to_bytes(), transitions=transitions,
            seed=int(self._train_rng.integers(2**63)), trained_at=self.evaluations,
        )  # fmt: skip

    def adopt(self, result: TrainingResult, reference_state: np.ndarray) -> None:
        """Make the trained weights the live model and re-sync imagination on them."""
        if self.model is None or self.imagination is None:
            raise RuntimeError(f"variant {self.name!r} has no model")
        self.model.load_bytes(result.weights)
        self.trained_at = result.trained_at
        self.imagination.resync(self.archive, reference_state)

    def imagine(self, batches: int = 1) -> int:
        """Up to ``batches`` slices of QD in imagination; returns imagined evaluations done."""
        if self.imagination is None or self.model is None or not self.model.trained:
            return 0
        before = self.imagination.imagined_evaluations
        for _ in range(batches):
            self.imagination.step()
        return self.imagination.imagined_evaluations - before

    # -- ask -----------------------------------------------------------------------------------

    def _explore_without_model(self, reason: str | None = None) -> Plan:
        if reason is None:
            reason = "random" if self.spec.random_only else "variation"
            if self.in_random_start:
                reason = "random start"
        return Plan(genotype=self.qd.ask(), mode=Mode.EXPLORE, reason=reason)

    def _recovery_plan(self, context: Context, reason: str) -> Plan:
        choice = self.recovery.choose(context.pose, self.archive)
        if not choice.makes_progress:
            return self._new_homing_plan(context)
        index = choice.index
        return Plan(
            genotype=self.archive.genotypes[index].copy(), mode=Mode.RECOVER, reason=reason,
            archive_id=int(self.archive.ids[index]),
            predicted_descriptor=self.archive.descriptors[index].copy(),
            predicted_fitness=float(self.archive.fitnesses[index]),
        )  # fmt: skip

    def _new_homing_plan(self, context: Context) -> Plan:
        """No archive controller brings the robot nearer: try a new one rather than repeat.

        With a trained model, the imagined candidate predicted to end nearest the centre;
        otherwise an exploration step. Either way the result joins the archive, which gives
        later recoveries more to choose from.
        """
        if self.model is not None and self.model.trained and self.imagination is not None:
            candidates = self.imagination.candidates()
            if len(candidates) > 0:
                z = self.config.zones
                choice = select_behaviour(
                    context.pose, candidates.descriptors, radius_m=z.exploration_radius_m,
                    beta_m=z.beta_m, priority="safety",
                )  # fmt: skip
                i = int(np.argmax(choice.exploration))
                return Plan(
                    genotype=candidates.genotypes[i].copy(), mode=Mode.RECOVER,
                    reason="recovery: imagined", candidate_id=int(candidates.ids[i]),
                    predicted_descriptor=candidates.descriptors[i].copy(),
                    predicted_fitness=float(candidates.fitness[i]),
                    disagreement=float(candidates.disagreement[i]),
                    exploration=float(choice.exploration[i]),
                )  # fmt: skip
        return Plan(genotype=self.qd.ask(), mode=Mode.RECOVER, reason="recovery: new controller")

    def ask(self, context: Context) -> Plan:
        """The next controller to execute from ``context``."""
        if self.spec.uses_recovery:
            mode = self.recovery.update(context.pose)
            if mode is Mode.STOP:
                return Plan(
                    genotype=np.zeros(GENOTYPE_DIM), mode=Mode.STOP, reason="left the recovery zone"
                )
            if mode is Mode.RECOVER and len(self.archive) > 0:
                return self._recovery_plan(context, "recovery")
        if self.in_random_start:
            return self._explore_without_model()
        if self.model is not None and self.model.trained and self.imagination is not None:
            return self._bsp_plan(context)
        return self._explore_without_model()

    def _bsp_plan(self, context: Context) -> Plan:
        assert self.imagination is not None
        candidates = self.imagination.candidates()
        if len(candidates) == 0:
            if self.spec.uses_recovery and len(self.archive) > 0:
                return self._recovery_plan(context, "no candidate")
            return self._explore_without_model("no candidate: variation")
        candidates, choice = self._select(context, candidates)
        index = choice.index
        reason = "bsp"
        if index is None:
            if self.spec.uses_recovery and len(self.archive) > 0:
                return self._recovery_plan(context, "no safe candidate")
            index = int(np.argmax(choice.exploration))
            reason = "no safe candidate: least unsafe"
        return Plan(
            genotype=candidates.genotypes[index].copy(), mode=Mode.EXPLORE, reason=reason,
            candidate_id=int(candidates.ids[index]),
            predicted_descriptor=candidates.descriptors[index].copy(),
            predicted_fitness=float(candidates.fitness[index]),
            disagreement=float(candidates.disagreement[index]),
            exploration=float(choice.exploration[index]), safe_candidates=int(choice.safe.sum()),
        )  # fmt: skip

    def _select(
        self, context: Context, candidates: Candidates
    ) -> tuple[Candidates, SelectionResult]:
        """The BSP over ``candidates``, with the shortlist re-predicted from the current state.

        The imagined predictions start from the reference state of the last re-sync, and
        the most novel of them are the most extreme predictions, where the model errs most.
        So the best ``imagination.shortlist`` safe candidates are rolled out again from the
        robot's actual state, and novelty is discounted by ``disagreement_penalty`` times
        the model's disagreement (both in metres) before the final choice.
        """
        cfg = self.config.imagination
        z = self.config.zones

        def discounted_novelty(c: Candidates) -> np.ndarray:
            return self.archive.novelty(c.descriptors) - cfg.disagreement_penalty * c.disagreement

        def choose(c: Candidates) -> SelectionResult:
            return select_behaviour(
                context.pose, c.descriptors, radius_m=z.exploration_radius_m, beta_m=z.beta_m,
                priority=cfg.priority, novelty=discounted_novelty(c), disagreement=c.disagreement,
            )  # fmt: skip

        first = choose(candidates)
        if first.index is None or cfg.shortlist == 0 or self.model is None:
            return candidates, first
        scores = {
            "novelty": discounted_novelty,
            "safety": lambda c: first.exploration,
            "disagreement": lambda c: c.disagreement,
        }
        score = scores[cfg.priority](candidates)
        ranked = np.argsort(-np.where(first.safe, score, -np.inf), kind="stable")
        short = ranked[: min(cfg.shortlist, int(first.safe.sum()))]
        rollout = self.model.rollout(context.state, candidates.genotypes[short])
        fresh = Candidates(
            ids=candidates.ids[short], genotypes=candidates.genotypes[short],
            descriptors=rollout.descriptors, fitness=rollout.fitness,
            heading_change=rollout.heading_change, disagreement=rollout.disagreement,
        )  # fmt: skip
        return fresh, choose(fresh)

    # -- tell ----------------------------------------------------------------------------------

    def tell(self, plan: Plan, outcome: Outcome) -> TellReport:
        """Report the execution of ``plan``; returns the archive's verdict."""
        if plan.mode is Mode.STOP:
            raise ValueError("tell: a STOP plan is not executed")
        genotype = validate_genotypes(plan.genotype)[0]
        self.evaluations += 1
        self.mode_counts[plan.mode] += 1
        if self.imagination is not None:
            self.imagination.mark_executed(genotype, plan.candidate_id)
        if plan.mode is Mode.RECOVER and plan.archive_id is not None:
            try:
                index = self.archive.index_of(plan.archive_id)
            except KeyError:  # replaced meanwhile: judge the measurement as a new controller
                index = None
            if index is not None:
                verdict = update_controller(
                    self.archive, index, outcome.fitness, outcome.descriptor,
                    outcome.heading_change_rad, alpha=self.config.recovery.alpha,
                )  # fmt: skip
                return TellReport(verdict, plan.mode)
        heading = np.array([outcome.heading_change_rad])
        return TellReport(
            self.qd.tell(genotype, outcome.fitness, outcome.descriptor, heading), plan.mode
        )

    def metrics(self) -> ArchiveMetrics:
        return self.archive.metrics()

    # -- state ---------------------------------------------------------------------------------

    # The state is numpy arrays and plain values (the checkpoint stores them without
    # pickling); the model's weights travel separately, as safetensors bytes
    # (:meth:`ProbabilisticEnsemble.to_bytes`), since they change only when retrained.

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly, except the model's weights."""
        return {
            "variant": self.name,
            "qd": self.qd.state(),
            "train_rng": copy.deepcopy(self._train_rng.bit_generator.state),
            "recovery_mode": self.recovery.mode.value,
            "evaluations": self.evaluations,
            "trained_at": self.trained_at,
            "mode_counts": {mode.value: count for mode, count in self.mode_counts.items()},
            "imagination": self.imagination.state() if self.imagination is not None else None,
        }

    @classmethod
    def from_state(
        cls, config: ExperimentConfig, state: Mapping[str, Any], model_weights: bytes | None
    ) -> RFQD:
        """The algorithm of ``config`` continued from :meth:`state` and the model's bytes;
        raises ValueError naming what does not fit ``config``."""
        algorithm = cls(config, variant=str(state["variant"]))
        loop = type(algorithm.qd).from_state(state["qd"])
        expected = make_archive(config).state()["params"]
        if loop.archive.state()["params"] != expected:
            raise ValueError(
                f"archive: saved parameters {loop.archive.state()['params']} differ from this "
                f"configuration's {expected}"
            )
        algorithm.qd = loop
        algorithm._train_rng.bit_generator.state = copy.deepcopy(state["train_rng"])
        algorithm.recovery.mode = Mode(state["recovery_mode"])
        algorithm.evaluations = int(state["evaluations"])
        algorithm.trained_at = int(state["trained_at"])
        algorithm.mode_counts = {
            mode: int(state["mode_counts"].get(mode.value, 0)) for mode in Mode
        }
        if algorithm.model is not None:
            if model_weights is None:
                raise ValueError(f"variant {algorithm.name!r} needs the model's weights")
            algorithm.model.load_bytes(model_weights)
        if algorithm.imagination is not None:
            if state.get("imagination") is None:
                raise ValueError(f"variant {algorithm.name!r} needs the imagination's state")
            algorithm.imagination.load_state(state["imagination"])
        return algorithm
