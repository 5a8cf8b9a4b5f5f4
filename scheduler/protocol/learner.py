"""The learner protocol's JSON messages (``rfqd/<robot>/learner/...``): the daemon's jobs,
the learner's outcomes, progress and status, and a fleet's shared archive.

The daemon sends jobs numbered in the order it issues them (``seq``) within one ``session``
(a random id per run segment, set by a sync); the learner answers each with a result of the
same number. :mod:`scheduler.learner.client` says when each job is sent.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from rfqd_rt.messages import Finite, Message, PoseMessage

State37 = Annotated[list[Finite], Field(min_length=37, max_length=37)]
Genotype = Annotated[list[Finite], Field(min_length=24, max_length=24)]


class ArchiveDeltaMessage(BaseModel):
    """What changed in the real archive (rfqd_rt.archive_replica.ArchiveDelta)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    removed_ids: list[int]
    ids: list[int]
    genotypes: list[Genotype]
    fitnesses: list[Finite]
    descriptors_m: list[tuple[Finite, Finite]]
    extras: list[list[Finite]]
    size: int = Field(ge=0)


class TrainJob(BaseModel):
    """Retrain on the buffer's rows ``first_row .. first_row + rows - 1`` (global row numbers:
    every transition ever added counts), all from episodes ``< episodes``."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["train"] = "train"
    seed: int = Field(ge=0)
    trained_at: int = Field(ge=0)
    episodes: int = Field(ge=0)
    first_row: int = Field(ge=0)
    rows: int = Field(ge=0)


class AdoptJob(BaseModel):
    """Make trained model ``version`` live; re-sync imagination from ``reference_state``."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["adopt"] = "adopt"
    version: int = Field(ge=1)
    reference_state: State37


class ImagineJob(BaseModel):
    """Propose and roll out one slice of QD in imagination (judged at its commit)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["imagine"] = "imagine"


class CommitJob(BaseModel):
    """Judge the slice of job ``slice_seq`` into the imagined archive (its simulated end)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["commit"] = "commit"
    slice_seq: int = Field(ge=0)


class SelectJob(BaseModel):
    """The BSP from the robot's pose and state (the selection service)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["select"] = "select"
    purpose: Literal["explore", "home"]
    pose: PoseMessage
    state: State37


class ShortlistJob(BaseModel):
    """The BSP's shortlist, re-predicted from this state, for a final choice made later by
    the daemon (asked before the running controller ends, so the robot need not wait)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["shortlist"] = "shortlist"
    pose: PoseMessage
    state: State37


class TipCheckJob(BaseModel):
    """Before a recovery controller is chosen: which of these elites does the model predict
    would tip the robot from this state (``recovery.avoid_tipping``)?"""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["tip_check"] = "tip_check"
    state: State37
    # The homing choice's first steps: at most rfqd_rt.recovery.MAX_FIRST_STEPS (a test keeps
    # the two equal; this module imports nothing of the algorithm).
    genotypes: list[Genotype] = Field(max_length=256)


class TellJob(BaseModel):
    """A judged execution: the archive's change and the genotype never to offer again (or
    one stopped for tipping the robot, ``tipped``: nor anything near it)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["tell"] = "tell"
    episode: int = Field(ge=0)
    genotype: Genotype
    candidate_id: int | None = None
    archive: ArchiveDeltaMessage
    time_s: Finite | None = None  # the daemon's clock when it told (a fleet's progress)
    tipped: bool = False


class PickJob(BaseModel):
    """A fleet robot's final choice among its shortlist, as it starts it: the fleet's
    learner counts it as an elite for the other robots' novelty until its tell."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["pick"] = "pick"
    predicted_descriptor_m: tuple[Finite, Finite]


class SnapshotJob(BaseModel):
    """The imagination's state now, for the daemon's checkpoint (bytes on learner/state)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["snapshot"] = "snapshot"


LearnerJob = Annotated[
    TrainJob
    | AdoptJob
    | ImagineJob
    | CommitJob
    | SelectJob
    | ShortlistJob
    | TipCheckJob
    | TellJob
    | SnapshotJob
    | PickJob,
    Field(discriminator="kind"),
]


class LearnerJobMessage(Message):
    """A job for the learner node, number ``seq`` of ``session``."""

    topic: ClassVar[str] = "learner/job"
    session: str = Field(min_length=1, max_length=64)
    seq: int = Field(ge=1)
    job: LearnerJob


class TrainOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["train"] = "train"
    version: int = Field(ge=1)
    trained_at: int = Field(ge=0)
    transitions: int = Field(ge=0)
    epochs: int = Field(ge=0)
    train_nll: Finite
    holdout_nll: Finite
    holdout_nll_before: Finite | None = None
    holdout_mse: Finite
    duration_s: Finite
    weights_bytes: int = Field(ge=0)  # the weights follow on learner/weights


class AdoptOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["adopt"] = "adopt"
    version: int = Field(ge=1)
    pending: int = Field(ge=0)  # genotypes queued to be re-predicted


class ImagineOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["imagine"] = "imagine"
    rolled_out: int = Field(ge=0)


class CommitOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["commit"] = "commit"
    kept: int = Field(ge=0)
    candidates: int = Field(ge=0)
    imagined_evaluations: int = Field(ge=0)
    model_version: int = Field(ge=0)
    descriptors_m: list[tuple[Finite, Finite]]  # the 16 least uncertain candidates
    disagreement_m: list[Finite]


class ChosenCandidate(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    candidate_id: int = Field(ge=0)
    genotype: Genotype
    predicted_descriptor_m: tuple[Finite, Finite]
    predicted_fitness: Finite
    disagreement_m: Finite
    predicted_std_m: Finite | None = None
    exploration: Finite
    is_safe: bool


class SelectOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["select"] = "select"
    offered: int = Field(ge=0)
    safe: int = Field(ge=0)
    chosen: ChosenCandidate | None = None


class CandidatesBlock(BaseModel):
    """Imagined candidates with their predictions, as parallel lists."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    ids: list[int]
    genotypes: list[Genotype]
    descriptors_m: list[tuple[Finite, Finite]]
    fitness: list[Finite]
    heading_change_rad: list[Finite]
    disagreement_m: list[Finite]
    predicted_std_m: list[Finite] | None = None  # re-predicted from the robot's state only


class ShortlistOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["shortlist"] = "shortlist"
    offered: int = Field(ge=0)
    model_version: int = Field(ge=0)
    shortlist: CandidatesBlock
    # A fleet's learner: the shared archive's descriptors, for the final choice's novelty.
    archive_descriptors_m: list[tuple[Finite, Finite]] | None = None


class TipCheckOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["tip_check"] = "tip_check"
    tipping: list[bool]  # one per genotype of the job, in its order
    model_version: int = Field(ge=0)


class TellOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["tell"] = "tell"
    archive_size: int = Field(ge=0)


class PickOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["pick"] = "pick"
    in_flight: int = Field(ge=0)  # picks of the fleet's robots not yet told


class SnapshotOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["snapshot"] = "snapshot"
    model_version: int = Field(ge=0)
    state_bytes: int = Field(ge=0)  # the state follows on learner/state


class SyncOutcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["sync"] = "sync"
    model_version: int = Field(ge=0)
    archive_size: int = Field(ge=0)
    buffer_rows: int = Field(ge=0)


class ErrorOutcome(BaseModel):
    """The job failed; ``resync``: the learner's copy is out of step, send a sync."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["error"] = "error"
    message: str
    resync: bool = False


LearnerOutcome = Annotated[
    TrainOutcome
    | AdoptOutcome
    | ImagineOutcome
    | CommitOutcome
    | SelectOutcome
    | ShortlistOutcome
    | TipCheckOutcome
    | TellOutcome
    | PickOutcome
    | SnapshotOutcome
    | SyncOutcome
    | ErrorOutcome,
    Field(discriminator="kind"),
]


class LearnerResultMessage(Message):
    """The answer to job ``seq``: what it did and what it cost (unscaled seconds)."""

    topic: ClassVar[str] = "learner/result"
    origin: ClassVar[str] = "learner"
    session: str = Field(min_length=1, max_length=64)
    seq: int = Field(ge=0)  # 0 answers the sync
    cost_s: Finite  # the cost model's, or the measured wall time (learner.cost)
    wall_s: Finite  # what it really took on the learner
    result: LearnerOutcome
    # HMAC-SHA256 of the other fields with the session's key (scheduler.protocol.auth);
    # None: an unauthenticated learner (no key), or a recording made before 2026-12-25.
    mac: str | None = Field(default=None, min_length=64, max_length=64)


class LearnerProgressMessage(Message):
    """How far a retraining (job ``seq``) has got: the daemon's world may advance that far."""

    topic: ClassVar[str] = "learner/progress"
    origin: ClassVar[str] = "learner"
    session: str = Field(min_length=1, max_length=64)
    seq: int = Field(ge=1)
    epochs: int = Field(ge=0)
    transitions: int = Field(ge=0)
    elapsed_s: Finite
    holdout_nll: Finite | None = None


class LearnerStatusMessage(Message):
    """The learner node's heartbeat (every second of its own clock)."""

    topic: ClassVar[str] = "learner/status"
    origin: ClassVar[str] = "learner"
    learner: str  # the node's id (host and process)
    session: str | None = None  # the run segment it serves (None: waiting for a sync)
    activity: Literal["waiting", "idle", "training", "imagining", "training and imagining"]
    model_version: int = Field(ge=0)
    buffer_rows: int = Field(ge=0)
    archive_size: int = Field(ge=0)
    candidates: int = Field(ge=0)
    jobs: int = Field(ge=0)
    dropped_messages: int = Field(ge=0)


class FleetArchiveMessage(Message):
    """A fleet's shared archive after one robot's execution was judged into it (published by
    the fleet's learner on ``rfqd/<fleet>/fleet/archive``)."""

    topic: ClassVar[str] = "fleet/archive"
    origin: ClassVar[str] = "learner"
    robot: str = Field(min_length=1, max_length=128)  # whose execution it was
    episode: int = Field(ge=0)  # its index on that robot
    robot_time_s: Finite | None = None  # that robot's clock when it was judged
    evaluations: int = Field(ge=0)  # judged into the shared archive, all robots
    robots: dict[str, int]  # of which each robot's
    size: int = Field(ge=0)
    coverage: Finite
    qd_score: Finite
    max_fitness: Finite | None
