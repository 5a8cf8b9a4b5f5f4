"""Poses from any motion-capture system through a small bridge, on a zenoh key.

The bridge publishes one JSON object per frame on ``rfqd/<robot>/<tracker.zenoh_key>``
(default ``rfqd/qutee/mocap/pose``)::

    {"time_s": 12.345, "position_m": [x, y, z], "quaternion_xyzw": [x, y, z, w], "valid": true}

in metres, Z up, ``time_s`` on the bridge's own clock (mapped to the loop's by
:class:`~drivers.mocap_stream.SourceClock`; null: use the receive time) and ``valid``
false for an untracked frame. A payload that is not such an object is counted in
``malformed`` and dropped.
"""

from __future__ import annotations

import asyncio
import math
from typing import Annotated

import zenoh
from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError

from drivers.mocap_stream import ThreadFedMocap

__all__ = ["TrackedPose", "ZenohMocap"]


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be finite")
    return value


Finite = Annotated[float, AfterValidator(_finite)]


class TrackedPose(BaseModel):
    """One frame from a bridge (module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    time_s: Finite | None = None
    position_m: tuple[Finite, Finite, Finite]
    quaternion_xyzw: tuple[Finite, Finite, Finite, Finite]
    valid: bool = True


class ZenohMocap(ThreadFedMocap):
    """Frames from :class:`TrackedPose` messages on ``key`` (module docstring)."""

    def __init__(self, session: zenoh.Session, key: str, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__(loop)
        self.key = key
        self._session = session
        self._subscriber: zenoh.Subscriber | None = None

    async def start(self) -> str:
        self._subscriber = self._session.declare_subscriber(self.key, self._on_sample)
        return f"zenoh key {self.key}"

    def _on_sample(self, sample: zenoh.Sample) -> None:  # zenoh's thread
        try:
            pose = TrackedPose.model_validate_json(sample.payload.to_bytes())
        except ValidationError:
            self.malformed += 1
            return
        self.push(pose.time_s, pose.position_m, pose.quaternion_xyzw, pose.valid)

    async def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None
