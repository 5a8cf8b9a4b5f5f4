"""What the real mocap sources share: frames handed over from a receiving thread, and the
mapping of the source's clock to the loop's.

:class:`ThreadFedMocap` is a :class:`~drivers.interface.MocapSource` whose frames are
pushed from any thread (a socket or zenoh callback) with :meth:`ThreadFedMocap.push`: each
is stamped with the loop's receive time there and queued on the loop; a consumer that
falls behind loses the oldest frames (``dropped``), never the newest.

:class:`SourceClock` maps source time stamps (the mocap's own clock, seconds) to the loop
clock: the offset is the smallest ``receive - source`` seen, i.e. the capture time is
estimated as if every frame travelled as fast as the fastest one. It underestimates the
latency by the transport's minimum (a millisecond or two on a LAN) and follows the
source's clock drift only downwards, so it restarts if the source clock jumps (a Motive
restart) by more than ``reset_after_s``.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import AsyncIterator

from drivers.interface import MocapFrame

__all__ = ["SourceClock", "ThreadFedMocap"]


class SourceClock:
    """Source time -> loop time (module docstring)."""

    def __init__(self, *, reset_after_s: float = 1.0) -> None:
        self._offset_s = math.inf
        self._reset_after_s = reset_after_s
        self._last_source_s: float | None = None

    def capture_time_s(self, source_s: float, receive_s: float) -> float:
        last = self._last_source_s
        if last is not None and abs(source_s - last) > self._reset_after_s:
            self._offset_s = math.inf  # the source restarted or jumped: learn again
        self._last_source_s = source_s
        self._offset_s = min(self._offset_s, receive_s - source_s)
        return source_s + self._offset_s


class ThreadFedMocap:
    """Frames pushed from other threads, delivered on the loop (module docstring)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, *, capacity: int = 64) -> None:
        self._loop = loop
        self._frames: deque[MocapFrame] = deque(maxlen=capacity)
        self._ready = asyncio.Event()
        self._clock = SourceClock()
        self.received = 0
        self.dropped = 0
        self.malformed = 0  # counted by the subclass that parses payloads

    def push(
        self, source_s: float | None, position_m: tuple[float, float, float],
        quaternion_xyzw: tuple[float, float, float, float], valid: bool,
    ) -> None:  # fmt: skip
        """From any thread: a frame seen at ``source_s`` on the source's clock (None:
        unknown, use the receive time)."""
        self._loop.call_soon_threadsafe(
            self._arrive, source_s, tuple(position_m), tuple(quaternion_xyzw), valid
        )

    def _arrive(self, source_s: float | None, position, quaternion, valid: bool) -> None:  # type: ignore[no-untyped-def]
        receive = self._loop.time()
        capture = receive
        if source_s is not None:
            capture = min(receive, self._clock.capture_time_s(source_s, receive))
        if len(self._frames) == self._frames.maxlen:
            self.dropped += 1
        self._frames.append(MocapFrame(capture, receive, position, quaternion, valid))
        self.received += 1
        self._ready.set()

    async def start(self) -> str:
        """Start receiving; returns what was found (subclasses connect here)."""
        return type(self).__name__

    async def close(self) -> None:
        """Stop receiving (subclasses release their sockets here)."""

    async def frames(self) -> AsyncIterator[MocapFrame]:
        while True:
            while self._frames:
                yield self._frames.popleft()
            self._ready.clear()
            await self._ready.wait()
