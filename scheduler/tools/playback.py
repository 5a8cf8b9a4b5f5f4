"""``rfqd-rt replay``: a recorded run back onto the bus, or printed as JSON lines.

Messages go out on the keys they were recorded under, in log-time order, spaced as they
were (divided by ``speed``; ``inf`` sends them back to back), so ``rfqd-rt monitor`` or any
zenoh subscriber sees the run again. A recording whose writer was killed replays up to its
last complete chunk. Topics can be filtered by their name below ``rfqd/<robot>/``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

import zenoh
from mcap.writer import MCAP0_MAGIC

from replay.mcap_file import RecordedMessage, Recording, read_recording

__all__ = ["load_for_replay", "missing_topics", "print_recording", "republish", "topics_of"]


def _topic(key: str) -> str:
    parts = key.split("/", 2)
    return parts[2] if len(parts) == 3 else key


def load_for_replay(
    path: Path, topics: Sequence[str] = ()
) -> tuple[Recording, list[RecordedMessage]]:
    """The recording and its messages (only ``topics`` if given), in log-time order."""
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path}")
    with path.open("rb") as stream:
        head = stream.read(len(MCAP0_MAGIC))
    if not MCAP0_MAGIC.startswith(head):  # not torn (that starts as MCAP): another file
        raise ValueError(f"{path} is not an MCAP recording: give a run folder or its run.mcap")
    recording = read_recording(path)
    wanted = set(topics)
    chosen = [m for m in recording.messages if not wanted or _topic(m.key) in wanted]
    chosen.sort(key=lambda m: m.log_time_s)
    return recording, chosen


def topics_of(recording: Recording) -> set[str]:
    """The topic names (below ``rfqd/<robot>/``) that ``recording`` holds messages of."""
    return {_topic(m.key) for m in recording.messages}


def missing_topics(wanted: Sequence[str], recorded: set[str]) -> str | None:
    """A one-line error for the ``wanted`` topics that no segment recorded, or None."""
    missing = sorted(set(wanted) - recorded)
    if not missing:
        return None
    return (f"no messages of topic {', '.join(repr(t) for t in missing)} in the recording; "
            f"it has {', '.join(sorted(recorded)) or 'none'}")  # fmt: skip


def print_recording(messages: Sequence[RecordedMessage], out: TextIO) -> int:
    """One JSON line per message: ``{"key", "log_time_s", "publish_time_s", "message"}``."""
    for m in messages:
        line = {
            "key": m.key, "log_time_s": m.log_time_s, "publish_time_s": m.publish_time_s,
            "message": json.loads(m.data),
        }  # fmt: skip
        out.write(json.dumps(line) + "\n")
    return len(messages)


def republish(
    session: zenoh.Session,
    messages: Sequence[RecordedMessage],
    *,
    speed: float,
    sleep: Callable[[float], None] = time.sleep,
    wall: Callable[[], float] = time.monotonic,
) -> int:
    """Put every message on its key with the recorded spacing divided by ``speed``."""
    if not speed > 0:
        raise ValueError(f"speed = {speed!r}: must be > 0 (inf: as fast as possible)")
    if not messages:
        return 0
    start_wall = wall()
    start_log = messages[0].log_time_s
    publishers: dict[str, zenoh.Publisher] = {}
    try:
        for m in messages:
            if not math.isinf(speed):
                due = start_wall + (m.log_time_s - start_log) / speed
                wait = due - wall()
                if wait > 0:
                    sleep(wait)
            publisher = publishers.get(m.key)
            if publisher is None:
                publisher = session.declare_publisher(
                    m.key, congestion_control=zenoh.CongestionControl.BLOCK
                )
                publishers[m.key] = publisher
            publisher.put(m.data, encoding=zenoh.Encoding.APPLICATION_JSON)
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
    return len(messages)
