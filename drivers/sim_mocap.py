"""Simulated motion capture: the simulated robot's body pose as a mocap system would send it.

Frames are captured at ``rate_hz`` on the loop's (simulated) clock and delivered
``latency_s`` later, in order. Each frame independently may be lost (``dropout_probability``:
never delivered, like a lost UDP packet) or be an outlier (``outlier_probability``: the
position is off by ``outlier_offset_m`` in a uniformly random direction, like a swapped
marker); every delivered frame carries Gaussian position noise (``position_noise_m`` per
axis) and a small random rotation (``orientation_noise_rad`` per axis of the rotation
vector). All draws come from the generator passed in, the same count per frame whatever
happens to it, so a seed fixes the whole stream.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections import deque
from collections.abc import AsyncIterator
from typing import Protocol

import numpy as np

from drivers.interface import MocapFrame
from rfqd_rt.config import MocapConfig
from rfqd_rt.pose import quaternion_from_rotation_vector, quaternion_multiply

__all__ = ["PoseSource", "SimulatedMocap"]


class _Pose(Protocol):
    time_s: float
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]


class PoseSource(Protocol):
    """The ground truth a simulated mocap observes (``QuteeSimulation`` is one)."""

    def base_pose(self) -> _Pose: ...


class SimulatedMocap:
    """A :class:`~drivers.interface.MocapSource` observing a simulated world."""

    def __init__(self, world: PoseSource, config: MocapConfig, rng: np.random.Generator) -> None:
        self._world = world
        self._config = config
        self._rng = rng
        self.captured = 0
        self.dropped = 0
        self.outliers = 0
        self.malformed = 0  # a simulation parses no payload

    def _observe(self, receive_delay_s: float) -> tuple[float, MocapFrame | None]:
        """Capture one frame now; returns (delivery time, frame or None if lost)."""
        c = self._config
        draws = self._rng.random(2)
        position_noise = self._rng.normal(0.0, 1.0, 3) * c.position_noise_m
        rotation_noise = self._rng.normal(0.0, 1.0, 3) * c.orientation_noise_rad
        direction = self._rng.normal(0.0, 1.0, 3)
        truth = self._world.base_pose()
        self.captured += 1
        deliver_at = truth.time_s + receive_delay_s
        if draws[0] < c.dropout_probability:
            self.dropped += 1
            return deliver_at, None
        position = np.asarray(truth.position_m) + position_noise
        if draws[1] < c.outlier_probability:
            self.outliers += 1
            norm = float(np.linalg.norm(direction)) or 1.0
            position = position + c.outlier_offset_m * direction / norm
        rotation = quaternion_multiply(
            quaternion_from_rotation_vector(rotation_noise), np.asarray(truth.quaternion_xyzw)
        )
        frame = MocapFrame(
            capture_time_s=truth.time_s,
            receive_time_s=deliver_at,
            position_m=tuple(float(v) for v in position),
            quaternion_xyzw=tuple(float(v) for v in rotation),
        )
        return deliver_at, frame

    async def frames(self) -> AsyncIterator[MocapFrame]:
        """Delivered frames, forever (stop iterating to stop the stream)."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self._config.rate_hz
        index = math.ceil(loop.time() / period - 1e-9)
        pending: deque[tuple[float, MocapFrame | None]] = deque()
        while True:
            next_capture = index * period
            next_event = min(next_capture, pending[0][0]) if pending else next_capture
            delay = next_event - loop.time()
            await asyncio.sleep(delay if delay > 0.0 else 0.0)
            now = loop.time()
            if next_capture <= now + 1e-9:
                pending.append(self._observe(self._config.latency_s))
                index += 1
            while pending and pending[0][0] <= now + 1e-9:
                _, frame = pending.popleft()
                if frame is not None:
                    yield dataclasses.replace(frame, receive_time_s=now)
