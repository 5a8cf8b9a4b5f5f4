"""Every bus topic under ``rfqd/<robot>/`` and its message type, and the runtime's keys.

The bus decodes by :data:`TOPICS`, the recorder writes a JSON Schema per entry; binary
payloads (:data:`BINARY_TOPICS`) are safetensors bytes, never pickle.
"""

from __future__ import annotations

from rfqd_rt.messages import DAEMON_MESSAGES, Message
from scheduler.protocol.learner import (
    FleetArchiveMessage,
    LearnerJobMessage,
    LearnerProgressMessage,
    LearnerResultMessage,
    LearnerStatusMessage,
)

__all__ = [
    "DAEMON_PRESENCE_TOPIC",
    "FALLBACK_TOPIC",
    "LEARNER_STATE_TOPIC",
    "LEARNER_WEIGHTS_TOPIC",
    "LIVELINESS_KEY",
    "STREAM_TOPICS",
    "SYNC_TOPIC",
    "TOPICS",
    "WEIGHTS_TOPIC",
]

_LEARNER_MESSAGES: tuple[type[Message], ...] = (
    LearnerJobMessage, LearnerResultMessage, LearnerProgressMessage, LearnerStatusMessage,
    FleetArchiveMessage,
)  # fmt: skip
TOPICS: dict[str, type[Message]] = {cls.topic: cls for cls in DAEMON_MESSAGES + _LEARNER_MESSAGES}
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
