"""One message type per bus topic: what travels under ``rfqd/<robot>/<topic>``.

Messages are frozen pydantic models: JSON on the wire, validated on the way in (a hostile
or malformed payload raises :class:`pydantic.ValidationError`, which the bus counts and
drops), and each has a JSON Schema (:func:`json_schema`) that the MCAP recorder stores so
Foxglove shows the fields. Times are the daemon's loop clock in seconds (``*_s``), poses
are in the run frame (the robot's pose at the start of the run is the origin, heading +x).

Model weights are the one binary payload: raw safetensors bytes, never pickle. The keys of
the runtime and the learner protocol are :mod:`scheduler.protocol`'s.

"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal, Self

from pydantic import BaseModel, ConfigDict, Field

from rfqd_rt.pose import Pose2D

__all__ = [
    "DAEMON_MESSAGES",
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
    "pose_message",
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


# Every message the daemon's own topics carry (the learner's are scheduler.protocol's).
DAEMON_MESSAGES: tuple[type[Message], ...] = (
    MocapMessage, StateMessage, JointsMessage, CommandMessage, EpisodeMessage,
    TransitionsMessage, ModelMessage, CandidatesMessage, ArchiveMessage, ElitesMessage,
    SafetyMessage, StatusMessage, ControlMessage,
)  # fmt: skip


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


def pose_message(pose: Pose2D) -> PoseMessage:
    """A floor pose as its message."""
    return PoseMessage(x_m=pose.x_m, y_m=pose.y_m, yaw_rad=pose.yaw_rad)


def finite_or_none(value: float | None) -> float | None:
    """``value`` unless it is None, NaN or infinite (an empty archive has no max)."""
    return None if value is None or not math.isfinite(value) else float(value)
