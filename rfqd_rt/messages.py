"""One message type per bus topic: what travels under ``rfqd/<robot>/<topic>``.

Messages are frozen pydantic models: JSON on the wire, validated on the way in (a hostile
or malformed payload raises :class:`pydantic.ValidationError`, which the bus counts and
drops), and each has a JSON Schema (:func:`json_schema`) that the MCAP recorder stores so
Foxglove shows the fields. Times are the daemon's loop clock in seconds (``*_s``), poses
are in the run frame (the robot's pose at the start of the run is the origin, heading +x).

Model weights are the one binary payload: raw safetensors bytes on ``model/weights``
(:data:`WEIGHTS_TOPIC`), never pickle.

Why one module of ~580 lines: it is the bus's schema, one short class per topic and per
learner job, read as a table; split, the topic registry (:data:`TOPICS`) and the JSON
Schemas recorded into every MCAP would be assembled from pieces.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal, Self

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "DAEMON_PRESENCE_TOPIC",
    "STREAM_TOPICS",
    "TOPICS",
    "WEIGHTS_TOPIC",
    "ArchiveMessage",
    "CandidatesMessage",
    "CommandMessage",
    "ControlMessage",
    "ElitesMessage",
    "EpisodeMessage",
    "JointsMessage",
    "Message",
    "MocapMessage",
    "ModelMessage",
    "PoseMessage",
    "SafetyMessage",
    "StateMessage",
    "StatusMessage",
    "TransitionsMessage",
    "finite_or_none",
    "json_line",
    "json_schema",
    "message_time_s",
]

Finite = Annotated[float, Field(allow_inf_nan=False)]


class Message(BaseModel):
    """Base of every bus message: immutable, unknown fields rejected, no NaN smuggled in."""

    model_config = ConfigDict(frozen=True, extra="forbid", ser_json_inf_nan="null")
    topic: ClassVar[str] = ""  # the key below rfqd/<robot>/, set per class
    # Who publishes it: the daemon, an operator, or the learner node. A daemon records what
    # it publishes itself and what the others send it.
    origin: ClassVar[str] = "daemon"

    @functools.cached_property
    def wire(self) -> bytes:
        """The message as JSON bytes, serialised once (the bus and the recorder share it)."""
        return self.model_dump_json().encode()

    def model_copy(self, *, update: Mapping[str, Any] | None = None, deep: bool = False) -> Self:
        copy = super().model_copy(update=update, deep=deep)
        copy.__dict__.pop("wire", None)  # the copy's fields differ: serialise it afresh
        return copy


class PoseMessage(BaseModel):
    """A floor pose in the run frame."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    x_m: Finite
    y_m: Finite
    yaw_rad: Finite


class MocapMessage(Message):
    """One raw motion-capture frame, as received."""

    topic: ClassVar[str] = "mocap"
    capture_time_s: Finite
    receive_time_s: Finite
    position_m: tuple[Finite, Finite, Finite]
    quaternion_xyzw: tuple[Finite, Finite, Finite, Finite]
    valid: bool


class StateMessage(Message):
    """The estimator's filtered body state after a frame (the watchdog acts on these)."""

    topic: ClassVar[str] = "state"
    time_s: Finite  # the estimate's time: the capture time of the last frame
    published_s: Finite  # when the estimator published it (the watchdog acts then)
    pose: PoseMessage
    height_m: Finite
    linear_velocity_m_s: tuple[Finite, Finite, Finite]  # run frame
    yaw_rate_rad_s: Finite
    tilt_rad: Finite
    tilt_rate_rad_s: Finite = 0.0  # how fast the tilt grows (negative: righting itself)
    distance_from_centre_m: Finite
    position_std_m: Finite
    frame: Literal[
        "init", "update", "manoeuvre", "outlier", "invalid", "stale", "frozen", "reinit", "clock"
    ]
    coasting_s: Finite = 0.0  # since the last accepted frame: how far the estimate is predicted
    jump_m: Finite = 0.0  # a restart that moved the pose this far: the tracking jumped


class JointsMessage(Message):
    """Measured joints at one control tick."""

    topic: ClassVar[str] = "joints"
    time_s: Finite
    positions_rad: list[Finite] = Field(min_length=12, max_length=12)
    velocities_rad_s: list[Finite] = Field(min_length=12, max_length=12)


class CommandMessage(Message):
    """Joint targets sent at one control tick."""

    topic: ClassVar[str] = "command"
    time_s: Finite
    episode: int = Field(ge=0)
    targets_rad: list[Finite] = Field(min_length=12, max_length=12)


class EpisodeMessage(Message):
    """One execution of one controller, completed or preempted."""

    topic: ClassVar[str] = "episode"
    index: int = Field(ge=0)
    mode: Literal["explore", "recover"]
    reason: str
    outcome: Literal["completed", "preempted"]
    genotype: list[Finite]
    start: PoseMessage
    end: PoseMessage
    descriptor_m: tuple[Finite, Finite]
    fitness: Finite
    verdict: Literal["added", "kept", "replaced", "rejected", "not judged"]
    predicted_descriptor_m: tuple[Finite, Finite] | None = None
    disagreement_m: Finite | None = None
    # The predictive spread of the end point: disagreement and the model's own noise (m).
    predicted_std_m: Finite | None = None
    # The model's picks: the online calibration's factor when chosen, so the model expected
    # an error of about disagreement_m * disagreement_scale (rfqd_rt.calibration).
    disagreement_scale: Finite | None = Field(default=None, gt=0)
    start_s: Finite
    end_s: Finite
    missed_ticks: int = Field(ge=0)
    max_lateness_s: Finite
    model_version: int = Field(ge=0)
    archive_id: int | None = None  # recovery: the real elite executed (and updated)


class TransitionsMessage(Message):
    """The model-rate transitions of one execution (the trainer's data)."""

    topic: ClassVar[str] = "transitions"
    episode: int = Field(ge=0)
    states: list[list[Finite]]  # (n, 37) at the model rate
    actions: list[list[Finite]]  # (n, action dim)
    next_states: list[list[Finite]]  # (n, 37)


class ModelMessage(Message):
    """A new model version; its weights follow as safetensors bytes on ``model/weights``."""

    topic: ClassVar[str] = "model"
    version: int = Field(ge=0)
    transitions: int = Field(ge=0)
    epochs: int = Field(ge=0)
    train_nll: Finite
    holdout_nll: Finite
    holdout_nll_before: Finite | None = None
    holdout_mse: Finite
    duration_s: Finite
    weights_bytes: int = Field(ge=0)


class CandidatesMessage(Message):
    """What imagination currently offers the BSP (the best few, predicted from the
    reference state of the last re-sync)."""

    topic: ClassVar[str] = "candidates"
    model_version: int = Field(ge=0)
    count: int = Field(ge=0)
    imagined_evaluations: int = Field(ge=0)
    descriptors_m: list[tuple[Finite, Finite]]
    disagreement_m: list[Finite]


class ArchiveMessage(Message):
    """The real archive's metrics after an execution."""

    topic: ClassVar[str] = "archive"
    evaluations: int = Field(ge=0)
    size: int = Field(ge=0)
    coverage: Finite
    qd_score: Finite
    max_fitness: Finite | None
    mean_fitness: Finite | None


class ElitesMessage(Message):
    """The real archive's elites after an execution: where each is and how good (for views
    such as Foxglove's; the checkpoint, not this, is the archive's record)."""

    topic: ClassVar[str] = "archive/elites"
    evaluations: int = Field(ge=0)
    ids: list[int]
    descriptors_m: list[tuple[Finite, Finite]]
    fitnesses: list[Finite]


class SafetyMessage(Message):
    """A safety event: what happened, where, and what the daemon did about it."""

    topic: ClassVar[str] = "safety"
    time_s: Finite
    event: Literal["zone_exit", "preemption", "stop", "fault", "resume", "hold"]
    cause: str
    pose: PoseMessage | None = None
    distance_from_centre_m: Finite | None = None


class StatusMessage(Message):
    """The daemon's heartbeat."""

    topic: ClassVar[str] = "status"
    time_s: Finite
    heartbeat: int = Field(ge=0)
    mode: Literal["starting", "explore", "recover", "paused", "halted", "stopping"]
    evaluations: int = Field(ge=0)
    preempted: int = Field(ge=0)
    uptime_s: Finite
    model_version: int = Field(ge=0)
    dropped_messages: int = Field(ge=0)
    # The learner node as the daemon sees it (none: a variant without a model).
    learner: Literal["none", "starting", "ready", "lost"] = "none"
    learner_activity: Literal["none", "idle", "training", "imagining", "training and imagining"] = (
        "none"
    )
    # Safety over this segment: stops for a fall and for leaving the recovery zone, and
    # executions preempted because the body was tipping; per hour of the segment's time.
    falls: int = Field(default=0, ge=0)
    zone_exits: int = Field(default=0, ge=0)
    tip_preemptions: int = Field(default=0, ge=0)
    falls_per_hour: Finite = 0.0
    zone_exits_per_hour: Finite = 0.0
    # The online calibration's factor now (rfqd_rt.calibration): the model expects its next
    # pick to miss by about its disagreement times this (None: no model, or it is off).
    disagreement_scale: Finite | None = Field(default=None, gt=0)
    # The zones (zones.*), so a view that joins late can draw them (None: not said).
    exploration_radius_m: Finite | None = None
    recovery_radius_m: Finite | None = None


class ControlMessage(Message):
    """An operator command."""

    topic: ClassVar[str] = "control"
    origin: ClassVar[str] = "operator"
    command: Literal["pause", "resume", "stop"]
    sender: str = ""


# -- the learner node's keys (rfqd/<robot>/learner/...) -----------------------------------------
#
# The daemon sends jobs, numbered in the order it issues them (``seq``), within one
# ``session`` (a random id per run segment, set by a sync); the learner answers each with a
# result of the same number. See scheduler.learner_client for the protocol and its timing.

State37 = Annotated[list[Finite], Field(min_length=37, max_length=37)]
Genotype = Annotated[list[Finite], Field(min_length=24, max_length=24)]


class ArchiveDeltaMessage(BaseModel):
    """What changed in the real archive (rfqd_rt.archive_mirror.ArchiveDelta)."""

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


_ALL: tuple[type[Message], ...] = (
    MocapMessage, StateMessage, JointsMessage, CommandMessage, EpisodeMessage,
    TransitionsMessage, ModelMessage, CandidatesMessage, ArchiveMessage, ElitesMessage,
    SafetyMessage,
    StatusMessage, ControlMessage, LearnerJobMessage, LearnerResultMessage,
    LearnerProgressMessage, LearnerStatusMessage, FleetArchiveMessage,
)  # fmt: skip
TOPICS: dict[str, type[Message]] = {cls.topic: cls for cls in _ALL}
WEIGHTS_TOPIC = "model/weights"
# A running daemon's zenoh liveliness token (`rfqd-rt monitor --list` finds the robots by it).
DAEMON_PRESENCE_TOPIC = "daemon/alive"
# Binary payloads of the learner protocol (safetensors; their metadata names session and seq).
SYNC_TOPIC = "learner/sync"  # daemon -> learner: the state to start from
LEARNER_WEIGHTS_TOPIC = "learner/weights"  # learner -> daemon: a trained model, optimiser included
LEARNER_STATE_TOPIC = "learner/state"  # learner -> daemon: the imagination's state (snapshot job)
FALLBACK_TOPIC = "learner/candidates"  # learner -> daemon: candidates to use if it is lost
LIVELINESS_KEY = (
    "learner/alive"  # learner's zenoh liveliness token: rfqd/<robot>/learner/alive/<id>
)
# High-rate streams: a newer sample supersedes a lost one, so under congestion they may be
# dropped. Everything else (episodes, archive, safety, control...) must arrive.
STREAM_TOPICS = frozenset({"mocap", "state", "joints", "command"})


def json_schema(message_type: type[Message]) -> str:
    """The message's JSON Schema (draft 2020-12) as a string, for MCAP channels."""
    return json.dumps(message_type.model_json_schema(mode="serialization"), sort_keys=True)


def json_line(key: str, topic: str, message: Message | bytes) -> str:
    """One message as a JSON line: ``{"key", "topic", "message"}``, or ``"bytes": n`` for a
    binary payload (what ``monitor --json`` and ``run --log json`` print)."""
    if isinstance(message, bytes):
        return json.dumps({"key": key, "topic": topic, "bytes": len(message)})
    body = message.model_dump(mode="json")
    return json.dumps({"key": key, "topic": topic, "message": body}, allow_nan=False)


def message_time_s(message: Message) -> float | None:
    """The time a message carries about itself (what MCAP calls publish time), if any."""
    for name in ("published_s", "time_s", "capture_time_s", "end_s"):
        value = getattr(message, name, None)
        if isinstance(value, float):
            return value
    return None


def finite_or_none(value: float | None) -> float | None:
    """``value`` unless it is None, NaN or infinite (an empty archive has no max)."""
    return None if value is None or not math.isfinite(value) else float(value)
