"""RF-QD and its ablations, the real side: archive, recovery and counters (the paper's variants).

=============== =============== ========= ==================================================
variant         dynamics model  recovery  what it executes while exploring
=============== =============== ========= ==================================================
``rfqd``        yes             yes       the BSP's pick among imagined candidates
``no-da``       no              yes       Iso+LineDD offspring of the real archive
``no-recovery`` yes             no        the BSP's pick; the run ends outside the ring
``map-elites``  no              no        Iso+LineDD offspring of the real archive
``random``      no              no        uniform random controllers (no learning)
``random-       no              yes       uniform random controllers, walked back by the
recovery``                                archive's: the baseline archive of what chance
                                          finds in as many real evaluations
=============== =============== ========= ==================================================

All share the meta-parameters: ``qd.initial_random`` random controllers first, retraining
after every ``model.retrain_every`` real evaluations, the same archive and variation.

The model side (ensemble, imagination, the BSP's ranking) is
:class:`rfqd_rt.learning.ModelLearner`. It runs in the learner node, another process, so
the decision is split in two halves around it::

    request = algorithm.plan(context)      # a Plan, or a request for the model side
    while not isinstance(request, Plan):
        if isinstance(request, TipCheckRequest):   # before recovery: which elites tip?
            tipping = ...the model side's (m,) bool, or None without one...
            request = algorithm.complete_tip_check(context, request, tipping)
        else:                                      # a SelectionRequest: the BSP's pick
            selection = ...the model side's answer, or None without one...
            request = algorithm.complete(context, request, selection)
    ... execute request.genotype, measure ...
    report = algorithm.tell(plan, outcome) # archive verdict (or controller update)

:meth:`RFQD.ask` does exactly that with a model side in this process (tests, benches), and
:meth:`train` / :meth:`imagine` drive that in-process model side as the sequential schedule
does. The runtime instead tells the real side what the learner did:
:meth:`model_adopted` when a new model is live.

Without recovery, or with no model yet, a model variant explores like MAP-Elites; when the
BSP finds no safe candidate a recovery variant runs one recovery controller,
``no-recovery`` the least unsafe candidate; when imagination has no candidate yet, it
explores like MAP-Elites too. When no archive controller brings the robot nearer the
centre, recovery tries a new one: with a model the imagined candidate ending nearest the
centre; without, the image of an elite that does (its mirror image or a quarter turn of it,
``recovery.symmetric_images``: :mod:`rfqd_rt.symmetry`), else an exploration step. With a
model (``recovery.avoid_tipping``), recovery first asks it which
of the elites it may pick it predicts would tip the robot from its state (a predicted tilt
within ``imagination.tip_margin_rad`` of ``robot.fall_tilt_rad``, the BSP's test) and
passes those over: an elite was once executed whole, but from another state.
"""

# Long module: the six variants' ask/tell over one archive, read as one decision.

from __future__ import annotations

import copy
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rfqd_rt.archive import AddResult, ArchiveMetrics, UnstructuredArchive
from rfqd_rt.calibration import DisagreementCalibration, is_model_pick
from rfqd_rt.config import ExperimentConfig, Variant
from rfqd_rt.controller import GENOTYPE_DIM, validate_genotypes
from rfqd_rt.pose import Pose2D
from rfqd_rt.qd import MapElites, RandomControllers, make_archive
from rfqd_rt.recovery import Mode, RecoveryPolicy, update_controller, with_passed_over
from rfqd_rt.seeding import rng_for
from rfqd_rt.symmetry import image_genotypes

if TYPE_CHECKING:  # the model side imports torch: only the in-process path needs it
    from rfqd_rt.imagination import ImaginedQD
    from rfqd_rt.learning import ModelLearner, Purpose, Selection, TrainingJob, TrainingResult
    from rfqd_rt.model import ProbabilisticEnsemble, TrainReport, Transitions

__all__ = [
    "RFQD",
    "VARIANTS",
    "Context",
    "LearningSnapshot",
    "Outcome",
    "Plan",
    "SelectionRequest",
    "TellReport",
    "TipCheckRequest",
    "VariantSpec",
]

# The reason of a recovery that runs an elite's image (rfqd_rt.symmetry), a new controller.
IMAGE_REASON = "recovery: image"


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
    # The navigation baseline (issue: "a random-controller archive built from the same number
    # of real evaluations"): plain random leaves the zone within ~10 executions.
    "random-recovery": VariantSpec(uses_model=False, uses_recovery=True, random_only=True),
}
# The names are the config's (rfqd_rt.config_runtime.Variant, where they are declared once).
if set(VARIANTS) != set(typing.get_args(Variant)):
    raise ImportError(f"VARIANTS {sorted(VARIANTS)} differ from run.variant's {Variant}")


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
    predicted_std: float | None = None  # the predictive spread of the end point (m)
    # The model's picks: the calibration's factor when chosen (expected error =
    # disagreement_scale * disagreement; rfqd_rt.calibration).
    disagreement_scale: float | None = None
    exploration: float | None = None  # eps at the predicted end
    safe_candidates: int | None = None


@dataclass(frozen=True, slots=True)
class Outcome:
    """What one execution measured."""

    fitness: float
    descriptor: np.ndarray  # (2,) final (x, y) in the start frame (m)
    heading_change_rad: float  # final heading relative to the start heading


@dataclass(frozen=True, slots=True)
class SelectionRequest:
    """The model side is wanted: a candidate for ``purpose`` from the robot's state."""

    purpose: Purpose


@dataclass(frozen=True, slots=True)
class TipCheckRequest:
    """The model side is wanted before a recovery controller is chosen: which of these
    elites does it predict would tip the robot from its state? (``recovery.avoid_tipping``)

    ``archive_ids`` (m,) and ``genotypes`` (m, 24) are the elites the homing choice may
    pick (:meth:`rfqd_rt.recovery.RecoveryPolicy.first_steps`); ``reason`` the plan's."""

    reason: str
    archive_ids: np.ndarray
    genotypes: np.ndarray


@dataclass(frozen=True, slots=True)
class TellReport:
    verdict: AddResult  # explore: the new controller's; recover: the updated controller's
    mode: Mode


@dataclass(frozen=True, slots=True)
class LearningSnapshot:
    """The model side's state at one moment, as a checkpoint keeps it."""

    model_version: int
    weights: bytes  # safetensors, optimiser state included
    imagination: Mapping[str, Any] | None  # ImaginedQD.state()


class RFQD:
    """Reset-Free QD and its ablations, the real side (module docstring); the variant is
    chosen by name."""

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
        # the QD loop's; this class adds the model side's answers and recovery around it.
        loop = RandomControllers if self.spec.random_only else MapElites
        self.qd: MapElites = loop.from_config(config, rng_for(seed, "algorithm"))
        self.recovery = RecoveryPolicy(
            exploration_radius_m=config.zones.exploration_radius_m,
            recovery_radius_m=config.zones.recovery_radius_m,
            beta_m=config.zones.beta_m,
        )
        self.evaluations = 0
        self.trained_at = 0
        self.model_version = 0  # of the live model (0: none yet)
        self.mode_counts = {mode: 0 for mode in Mode}
        # Every judged genotype, in order: the imagination never offers them again, and a
        # learner that starts afresh learns them from here.
        self.executed: list[np.ndarray] = []
        # The genotypes the watchdog stopped for tipping the robot (in ``executed`` too):
        # the imagination offers nothing near them again (imagination.tip_ban_radius).
        self.tipped: list[np.ndarray] = []
        # The model side's latest state, for checkpoints: kept up to date by whoever runs
        # the model side (the in-process one below, or the runtime for a learner node).
        self.snapshot: LearningSnapshot | None = None
        self._local: ModelLearner | None = None
        # How far the executed picks missed, in units of the model's disagreement.
        self.calibration = DisagreementCalibration(
            window=config.imagination.calibration_window,
            min_picks=config.imagination.calibration_min_picks,
        )

    @property
    def archive(self) -> UnstructuredArchive:
        """The real archive."""
        return self.qd.archive

    @property
    def in_random_start(self) -> bool:
        return self.qd.evaluations < self.config.qd.initial_random

    @property
    def model_ready(self) -> bool:
        """True when a trained model is live (the BSP can be asked)."""
        return self.spec.uses_model and self.model_version > 0

    # -- the in-process model side ---------------------------------------------------------

    def local_learner(self) -> ModelLearner:
        """The model side in this process (built on first use, from :attr:`snapshot`)."""
        if not self.spec.uses_model:
            raise RuntimeError(f"variant {self.name!r} has no model")
        if self._local is None:
            from rfqd_rt.learning import ModelLearner

            local = ModelLearner(self.config, lambda: self.archive)
            if self.snapshot is not None:
                local.load(self.snapshot.weights, self.snapshot.imagination)
            if self.snapshot is None or self.snapshot.imagination is None:
                for genotype in self.executed:
                    local.mark_executed(genotype, None)
                for genotype in self.tipped:
                    local.mark_tipped(genotype, None)
            self._local = local
        return self._local

    @property
    def model(self) -> ProbabilisticEnsemble | None:
        """The in-process model (None for the variants without one)."""
        return self.local_learner().model if self.spec.uses_model else None

    @property
    def imagination(self) -> ImaginedQD | None:
        """The in-process imagination (None for the variants without a model)."""
        return self.local_learner().imagination if self.spec.uses_model else None

    def _local_snapshot(self, *, with_weights: bool = True) -> LearningSnapshot | None:
        local = self._local
        if local is None or not local.model.trained:
            return self.snapshot
        version = local.model.version
        if not with_weights:
            return LearningSnapshot(version, b"", local.state())
        if self.snapshot is None or self.snapshot.model_version != version:
            # Serialising the weights costs tens of ms: once per model version.
            self.snapshot = LearningSnapshot(version, local.weights(), None)
        return LearningSnapshot(version, self.snapshot.weights, local.state())

    # -- model -----------------------------------------------------------------------------

    def training_due(self) -> bool:
        """True when the model should be retrained before the next evaluation."""
        if not self.spec.uses_model or self.in_random_start:
            return False
        return (
            self.trained_at == 0
            or self.evaluations - self.trained_at >= self.config.model.retrain_every
        )

    def next_training_seed(self) -> int:
        """The seed of the next retraining (from the run's training stream)."""
        return int(self._train_rng.integers(2**63))

    def model_adopted(self, version: int, trained_at: int) -> None:
        """A model trained on the data of ``trained_at`` evaluations is now live."""
        self.model_version = version
        self.trained_at = trained_at

    def training_job(self, transitions: Transitions) -> TrainingJob:
        """A retraining of the in-process model on ``transitions``."""
        return self.local_learner().training_job(
            transitions, seed=self.next_training_seed(), trained_at=self.evaluations
        )

    def adopt(self, result: TrainingResult, reference_state: np.ndarray) -> None:
        """Make a trained model live in the in-process model side and re-sync imagination."""
        self.local_learner().adopt(result.weights, reference_state)
        self.model_adopted(result.version, result.trained_at)

    def train(self, transitions: Transitions, reference_state: np.ndarray) -> TrainReport:
        """Retrain the in-process model and re-sync imagination on it (sequential schedule)."""
        from rfqd_rt.learning import run_training_job

        result = run_training_job(self.config, self.training_job(transitions))
        self.adopt(result, reference_state)
        return result.report

    def imagine(self, batches: int = 1) -> int:
        """Up to ``batches`` in-process slices of QD in imagination; returns imagined
        evaluations done."""
        if not self.model_ready:
            return 0
        return self.local_learner().imagine(batches)

    # -- ask -------------------------------------------------------------------------------

    def _explore_without_model(self, reason: str | None = None) -> Plan:
        if reason is None:
            reason = "random" if self.spec.random_only else "variation"
            if self.in_random_start:
                reason = "random start"
        return Plan(genotype=self.qd.ask(), mode=Mode.EXPLORE, reason=reason)

    def _recovery_plan(
        self, context: Context, reason: str
    ) -> Plan | SelectionRequest | TipCheckRequest:
        if self.model_ready and self.config.recovery.avoid_tipping:
            positions = self.recovery.first_steps(context.pose, self.archive)
            return TipCheckRequest(
                reason=reason, archive_ids=self.archive.ids[positions].copy(),
                genotypes=self.archive.genotypes[positions].copy(),
            )  # fmt: skip
        return self._homing_plan(context, reason, excluded=None)

    def complete_tip_check(
        self, context: Context, request: TipCheckRequest, tipping: np.ndarray | None
    ) -> Plan | SelectionRequest:
        """The recovery plan once the model side has said which of ``request``'s elites it
        predicts would tip the robot (``tipping``, (m,) bool; None: it could not say, and
        the choice is made as without a model)."""
        if tipping is None:
            return self._homing_plan(context, request.reason, excluded=None)
        tipping = np.asarray(tipping, dtype=bool)
        if tipping.shape != request.archive_ids.shape:
            raise ValueError(
                f"tip check: {tipping.shape[0] if tipping.ndim else 0} answers for "
                f"{len(request.archive_ids)} elites"
            )
        # Only elites asked about and not predicted to tip may go first. The others are
        # never nearer than those asked about (first_steps), so they matter only when all
        # of those tip; then they are not run unasked either.
        allowed = np.isin(self.archive.ids, request.archive_ids[~tipping])
        passed_over = int(tipping.sum())
        return self._homing_plan(
            context, request.reason, excluded=~allowed, passed_over=passed_over
        )

    def _homing_plan(
        self, context: Context, reason: str, *, excluded: np.ndarray | None, passed_over: int = 0
    ) -> Plan | SelectionRequest:
        choice = self.recovery.choose(context.pose, self.archive, excluded=excluded)
        if choice is None or not choice.makes_progress:
            # No archive controller brings the robot nearer: try a new one rather than
            # repeat a useless one (it joins the archive, which helps later recoveries).
            if self.model_ready:
                return SelectionRequest("home")
            # Without a model a new controller goes anywhere; an elite's image goes where
            # the image of the elite's walk goes, within about 2 cm, as the elite would.
            return self._image_plan(context) or self._new_controller_plan()
        index = choice.index
        reason = with_passed_over(reason, passed_over)
        return Plan(
            genotype=self.archive.genotypes[index].copy(), mode=Mode.RECOVER, reason=reason,
            archive_id=int(self.archive.ids[index]),
            predicted_descriptor=self.archive.descriptors[index].copy(),
            predicted_fitness=float(self.archive.fitnesses[index]),
        )  # fmt: skip

    def _image_plan(self, context: Context) -> Plan | None:
        """An elite's image that brings the robot nearer (``recovery.symmetric_images``):
        executed as a new controller, so its measurement is judged by the archive."""
        if not self.config.recovery.symmetric_images:
            return None
        choice = self.recovery.choose_image(context.pose, self.archive)
        if choice is None or not choice.makes_progress:
            return None
        genotype = image_genotypes(
            self.archive.genotypes[choice.index], choice.image,
            samples=self.config.controller.samples_per_period,
        )[0]  # fmt: skip
        return Plan(
            genotype=genotype, mode=Mode.RECOVER, reason=IMAGE_REASON,
            predicted_descriptor=choice.descriptor_m,
        )  # fmt: skip

    def _new_controller_plan(self) -> Plan:
        return Plan(genotype=self.qd.ask(), mode=Mode.RECOVER, reason="recovery: new controller")

    def plan(self, context: Context) -> Plan | SelectionRequest | TipCheckRequest:
        """The next controller to execute from ``context``, or the request for the model
        side (the BSP's, or a tip check before recovery)."""
        if self.spec.uses_recovery:
            mode = self.recovery.update(context.pose)
            if mode is Mode.STOP:
                return Plan(
                    genotype=np.zeros(GENOTYPE_DIM), mode=Mode.STOP, reason="left the recovery zone"
                )
            if mode is Mode.RECOVER and len(self.archive) > 0:
                return self._recovery_plan(context, "recovery")
        if self.in_random_start or not self.model_ready:
            return self._explore_without_model()
        return SelectionRequest("explore")

    def complete(
        self, context: Context, request: SelectionRequest, selection: Selection | None
    ) -> Plan | SelectionRequest | TipCheckRequest:
        """The plan once the model side has answered ``request`` (None: it could not)."""
        s = selection
        if request.purpose == "home":
            if s is None or not s.chosen:
                return self._new_controller_plan()
            return Plan(
                genotype=np.asarray(s.genotype).copy(), mode=Mode.RECOVER,
                reason="recovery: imagined", candidate_id=s.candidate_id,
                predicted_descriptor=s.predicted_descriptor, predicted_fitness=s.predicted_fitness,
                disagreement=s.disagreement, predicted_std=s.predicted_std,
                disagreement_scale=self._disagreement_scale(s), exploration=s.exploration,
            )  # fmt: skip
        if s is None or not s.chosen:
            # Nothing imagined yet (a model just adopted, or none at hand): exploring like
            # MAP-Elites inside the zone is safe; the watchdog guards the ring.
            return self._explore_without_model("no candidate: variation")
        reason = "bsp: stale candidates" if s.stale else "bsp"
        if not s.is_safe:
            if self.spec.uses_recovery and len(self.archive) > 0:
                return self._recovery_plan(context, "no safe candidate")
            reason = "no safe candidate: least unsafe"
        return Plan(
            genotype=np.asarray(s.genotype).copy(), mode=Mode.EXPLORE, reason=reason,
            candidate_id=s.candidate_id, predicted_descriptor=s.predicted_descriptor,
            predicted_fitness=s.predicted_fitness, disagreement=s.disagreement,
            predicted_std=s.predicted_std, disagreement_scale=self._disagreement_scale(s),
            exploration=s.exploration, safe_candidates=s.safe,
        )  # fmt: skip

    def _disagreement_scale(self, selection: Selection) -> float | None:
        """The calibration's factor for a pick that states a disagreement (None: it has
        none, or the calibration is off)."""
        if selection.disagreement is None or not self.calibration.enabled:
            return None
        return self.calibration.scale

    def ask(self, context: Context) -> Plan:
        """The next controller to execute from ``context``, asking the in-process model side."""
        request = self.plan(context)
        while not isinstance(request, Plan):
            local = self.local_learner()
            if isinstance(request, TipCheckRequest):
                tipping = local.predicted_tipping(context.state, request.genotypes)
                request = self.complete_tip_check(context, request, tipping)
            else:
                selection = local.select(context.pose, context.state, request.purpose)
                request = self.complete(context, request, selection)
        return request

    # -- tell ------------------------------------------------------------------------------

    def tell(self, plan: Plan, outcome: Outcome) -> TellReport:
        """Report the execution of ``plan``; returns the archive's verdict."""
        if plan.mode is Mode.STOP:
            raise ValueError("tell: a STOP plan is not executed")
        genotype = validate_genotypes(plan.genotype)[0]
        self.evaluations += 1
        self.mode_counts[plan.mode] += 1
        if (
            is_model_pick(plan.reason)
            and plan.predicted_descriptor is not None
            and plan.disagreement is not None
        ):
            missed_m = np.subtract(outcome.descriptor, plan.predicted_descriptor)
            error = float(np.linalg.norm(missed_m))
            self.calibration.observe(error, plan.disagreement)
        if self.spec.uses_model:
            self.executed.append(genotype.copy())
            if self._local is not None:
                self._local.mark_executed(genotype, plan.candidate_id)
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

    def discard(self, plan: Plan) -> None:
        """``plan``'s controller was stopped for endangering the robot (it tipped it): not
        judged, and never to be proposed again, nor any controller within
        ``imagination.tip_ban_radius`` of it (the BSP would pick the same one, or a close
        relative the model also predicts safe, at once)."""
        genotype = validate_genotypes(plan.genotype)[0]
        if self.spec.uses_model:
            self.executed.append(genotype.copy())
            self.tipped.append(genotype.copy())
            if self._local is not None:
                self._local.mark_tipped(genotype, plan.candidate_id)

    def metrics(self) -> ArchiveMetrics:
        return self.archive.metrics()

    # -- state -----------------------------------------------------------------------------

    # The state is numpy arrays and plain values (the checkpoint stores them without
    # pickling); the model's weights travel separately, as safetensors bytes
    # (:meth:`learning_snapshot`), since they change only when retrained.

    def learning_snapshot(self) -> LearningSnapshot | None:
        """The model side's weights and imagination now (None before the first model)."""
        return self._local_snapshot()

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly, except the model's weights."""
        snapshot = self._local_snapshot(with_weights=False)
        dim = GENOTYPE_DIM
        return {
            "variant": self.name,
            "qd": self.qd.state(),
            "train_rng": copy.deepcopy(self._train_rng.bit_generator.state),
            "recovery_mode": self.recovery.mode.value,
            "evaluations": self.evaluations,
            "trained_at": self.trained_at,
            "model_version": self.model_version,
            "mode_counts": {mode.value: count for mode, count in self.mode_counts.items()},
            "executed": np.array(self.executed).reshape(-1, dim),
            "tipped": np.array(self.tipped).reshape(-1, dim),
            "calibration_ratios": self.calibration.state(),
            "imagination": snapshot.imagination if snapshot is not None else None,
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
        imagination = state.get("imagination")
        executed = state.get("executed")
        if executed is None and imagination is not None:  # checkpoints before "executed"
            executed = imagination["executed_genotypes"]
        if executed is not None:
            algorithm.executed = [np.array(g) for g in np.asarray(executed)]
        tipped = state.get("tipped")  # None: a checkpoint from before it was kept
        if tipped is not None:
            algorithm.tipped = [np.array(g) for g in np.asarray(tipped).reshape(-1, GENOTYPE_DIM)]
        ratios = state.get("calibration_ratios")  # None: a checkpoint from before it
        if ratios is not None:
            algorithm.calibration.load(np.asarray(ratios).reshape(-1))
        if algorithm.spec.uses_model and (model_weights is not None or imagination is not None):
            if model_weights is None:
                raise ValueError(f"variant {algorithm.name!r} needs the model's weights")
            if imagination is None:
                raise ValueError(f"variant {algorithm.name!r} needs the imagination's state")
            version = int(state.get("model_version") or _weights_version(model_weights))
            algorithm.model_version = version
            algorithm.snapshot = LearningSnapshot(version, model_weights, imagination)
        return algorithm


def _weights_version(weights: bytes) -> int:
    """The model version in a weights blob's safetensors metadata."""
    import json

    header = json.loads(weights[8 : 8 + int.from_bytes(weights[:8], "little")])
    return int(header.get("__metadata__", {}).get("version", 0))
