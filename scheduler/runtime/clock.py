"""The clock: the event loop's own time, real on hardware and simulated in simulation.

Every task reads time through :class:`LoopClock`, which is nothing but the running event
loop's ``time()`` with absolute-deadline sleeps and periodic ticks on top. What differs
between hardware and simulation is the loop:

- on hardware, a standard asyncio loop: ``time()`` is ``time.monotonic()``;
- in simulation, a :class:`SimulatedTimeEventLoop`: ``time()`` is the world's simulated
  time, and when every task is waiting on a timer the loop does not sleep but *advances
  the world* (steps the physics) to the earliest timer. At ``speed=inf`` it never waits on
  the wall clock; at ``speed=N`` it paces the world to N simulated seconds per wall second.

A simulated loop can also be *held* (:meth:`SimulatedTimeEventLoop.hold`): while a hold
at ``t`` is active the world stays strictly before ``t`` and the loop waits on I/O
instead. That is how compute becomes part of simulated time: a learner job due at ``t`` holds
the world there until its result has really arrived (the world waits for the learner, never
the reverse), and the timer that delivers the result at ``t`` then fires in its place among
the world's own timers, whatever the wall clock did meanwhile.

Because every asyncio timer (``asyncio.sleep``, ``wait_for``, ``call_at``) runs on the
loop's time, the same task code runs unchanged on both, and tests can exercise timing
behaviour without waiting on the wall clock. I/O readiness (zenoh callbacks delivered with
``call_soon_threadsafe``, subprocess pipes) is still polled on every turn of the loop, so
messages from other threads and processes are serviced in simulated runs too.
"""

from __future__ import annotations

import asyncio
import math
import selectors
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Protocol, TypeVar

__all__ = [
    "Hold",
    "LoopClock",
    "SimulatedTimeEventLoop",
    "SimulatedWorld",
    "Tick",
    "TimeOnlyWorld",
    "run_simulated",
]

T = TypeVar("T")

# Past this lag behind the wall clock a paced loop stops trying to catch up (which would run
# the world at full speed for a while) and re-anchors: pacing is "as on hardware", not "make
# up for lost time".
_MAX_PACING_LAG_S = 0.25


class SimulatedWorld(Protocol):
    """Anything whose time advances only when told to: the physics world, or a test stub."""

    @property
    def time_s(self) -> float: ...

    def advance_to(self, t_s: float) -> None:
        """Advance to the next step at or past ``t_s``; afterwards ``time_s >= t_s - 1e-10``
        (the loop fires timers within 1 ns, so a smaller shortfall would stall it). A world
        that advances in steps says how long they are as ``physics_dt_s`` (holds stop it a
        step and a half early)."""


class TimeOnlyWorld:
    """A world with nothing in it but time, optionally stepped in increments of ``step_s``."""

    def __init__(self, *, step_s: float = 0.0, start_s: float = 0.0) -> None:
        self._time_s = start_s
        self._step_s = step_s

    @property
    def time_s(self) -> float:
        return self._time_s

    @property
    def physics_dt_s(self) -> float:
        """Its step (0: continuous), as a stepped world tells the loop."""
        return self._step_s

    def advance_to(self, t_s: float) -> None:
        if t_s <= self._time_s:
            return
        if self._step_s > 0.0:
            steps = math.ceil((t_s - self._time_s) / self._step_s - 1e-9)
            self._time_s += steps * self._step_s
        else:
            self._time_s = t_s


# While held, the loop waits on I/O this long at a time (wall s) before looking again: the
# result that releases a hold wakes it at once; this only bounds a wait nobody ends.
_HOLD_POLL_S = 0.05


class Hold:
    """Keeps a simulated world strictly before ``limit_s`` until released (see the module
    docstring); :meth:`move_to` raises the limit (never lowers it)."""

    def __init__(self, holds: list[Hold], limit_s: float) -> None:
        self._holds = holds
        self.limit_s = limit_s
        holds.append(self)

    @property
    def active(self) -> bool:
        return self in self._holds

    def move_to(self, limit_s: float) -> None:
        self.limit_s = max(self.limit_s, limit_s)

    def release(self) -> None:
        """Let the world go on (idempotent)."""
        if self in self._holds:
            self._holds.remove(self)


class _WorldAdvancingSelector(selectors.BaseSelector):
    """A selector that turns "sleep for ``timeout``" into "advance the world by ``timeout``"."""

    def __init__(
        self, world: SimulatedWorld, speed: float, wall: Callable[[], float] = time.monotonic
    ) -> None:
        self._inner = selectors.DefaultSelector()
        self._world = world
        self._speed = speed
        self._wall = wall
        self._anchor: tuple[float, float] | None = None  # (wall, simulated) at pacing start
        self.holds: list[Hold] = []
        # How far before a hold's limit the world must stop: a timer at the limit must not
        # fire (the loop fires timers within 1 ns), and a stepped world lands on the first
        # step at or past its target, so aim one and a half steps early.
        step = float(getattr(world, "physics_dt_s", 0.0))
        self._hold_margin_s = max(1.5 * step, 1e-6)
        self.held_wall_s = 0.0  # wall time spent waiting for holds (bench/perf/realtime.py)

    def _hold_target(self, target_s: float) -> float | None:
        """``target_s`` clamped by the holds; None when the world may not move at all."""
        if not self.holds:
            return target_s
        limit = min(h.limit_s for h in self.holds) - self._hold_margin_s
        if target_s <= limit:
            return target_s
        if limit <= self._world.time_s:
            return None
        return limit

    def _held_select(self):  # type: ignore[no-untyped-def]
        started = self._wall()
        events = self._inner.select(_HOLD_POLL_S)
        self.held_wall_s += self._wall() - started
        return events

    # Registration is the inner selector's business.
    def register(self, fileobj, events, data=None):  # type: ignore[no-untyped-def]
        return self._inner.register(fileobj, events, data)

    def unregister(self, fileobj):  # type: ignore[no-untyped-def]
        return self._inner.unregister(fileobj)

    def modify(self, fileobj, events, data=None):  # type: ignore[no-untyped-def]
        return self._inner.modify(fileobj, events, data)

    def get_map(self):  # type: ignore[no-untyped-def]
        return self._inner.get_map()

    def close(self) -> None:
        self._inner.close()

    def select(self, timeout: float | None = None):  # type: ignore[no-untyped-def]
        if timeout is None:
            # No timer at all: only I/O (another thread, another process) can wake the loop.
            return self._inner.select(None)
        if timeout <= 0.0:
            return self._inner.select(0)
        target_s = self._hold_target(self._world.time_s + timeout)
        if target_s is None:
            return self._held_select()
        if math.isinf(self._speed):
            events = self._inner.select(0)
            if not events:
                self._world.advance_to(target_s)
            return events
        return self._paced_select(target_s)

    def pacing_lag_s(self) -> float:
        """Wall seconds by which the world is behind its paced schedule now (0 unpaced)."""
        if math.isinf(self._speed) or self._anchor is None:
            return 0.0
        anchor_wall, anchor_sim = self._anchor
        return (self._wall() - anchor_wall) - (self._world.time_s - anchor_sim) / self._speed

    def _paced_select(self, target_s: float):  # type: ignore[no-untyped-def]
        wall_now = self._wall()
        sim_now = self._world.time_s
        if self._anchor is None:
            self._anchor = (wall_now, sim_now)
        anchor_wall, anchor_sim = self._anchor
        if (wall_now - anchor_wall) * self._speed - (sim_now - anchor_sim) > _MAX_PACING_LAG_S:
            self._anchor = anchor_wall, anchor_sim = wall_now, sim_now
        wall_deadline = anchor_wall + (target_s - anchor_sim) / self._speed
        events = self._inner.select(max(0.0, wall_deadline - wall_now))
        if events:
            reached = anchor_sim + (self._wall() - anchor_wall) * self._speed
            target_s = min(target_s, reached)
        if target_s > self._world.time_s:
            self._world.advance_to(target_s)
        return events


class SimulatedTimeEventLoop(asyncio.SelectorEventLoop):
    """An asyncio loop whose time is ``world.time_s`` and that advances the world when idle."""

    def __init__(self, world: SimulatedWorld, *, speed: float = math.inf) -> None:
        self.world = world
        self.speed = speed
        super().__init__(selector=_WorldAdvancingSelector(world, speed))
        if not speed > 0.0:
            self.close()
            raise ValueError(f"speed = {speed!r}: must be > 0 (inf: as fast as possible)")

    def time(self) -> float:
        return self.world.time_s

    def hold(self, limit_s: float) -> Hold:
        """Keep the world strictly before ``limit_s`` until the hold is released."""
        return Hold(self._simulated_selector().holds, limit_s)

    @property
    def held_wall_s(self) -> float:
        """Wall seconds the loop has spent waiting for holds (the world waiting for compute)."""
        return self._simulated_selector().held_wall_s

    def _simulated_selector(self) -> _WorldAdvancingSelector:
        selector = self._selector
        assert isinstance(selector, _WorldAdvancingSelector)
        return selector

    def pacing_lag_s(self) -> float:
        """How late, in wall seconds, the loop runs behind ``speed`` x the wall clock now:
        at a timer's callback, that timer's wall-clock lateness (what ``--speed 1`` users
        feel as control-tick lateness)."""
        return self._simulated_selector().pacing_lag_s()


def run_simulated(
    main: Callable[[], Awaitable[T]], world: SimulatedWorld, *, speed: float = math.inf
) -> T:
    """Run ``main()`` to completion on a :class:`SimulatedTimeEventLoop` over ``world``."""

    async def _main() -> T:
        return await main()

    with asyncio.Runner(loop_factory=lambda: SimulatedTimeEventLoop(world, speed=speed)) as runner:
        return runner.run(_main())


@dataclass(frozen=True, slots=True)
class Tick:
    """One periodic deadline: its index, its due time and how late the task woke (s)."""

    index: int
    deadline_s: float
    lateness_s: float
    missed: int


class LoopClock:
    """Time of the running event loop, with absolute deadlines (never drifting sleeps)."""

    def now_s(self) -> float:
        return asyncio.get_running_loop().time()

    async def sleep_until(self, t_s: float, *, wake: asyncio.Event | None = None) -> bool:
        """Sleep until the loop's time reaches ``t_s`` (returns at once if it has), or until
        ``wake`` is set, whichever comes first.

        Returns:
            False if ``wake`` is set (it was, or it was set first), True otherwise.
        """
        loop = asyncio.get_running_loop()
        if wake is not None and wake.is_set():
            await asyncio.sleep(0)
            return False
        if t_s <= loop.time():
            await asyncio.sleep(0)
            return True
        future = loop.create_future()
        handle = loop.call_at(t_s, _resolve, future)
        waiter = None
        if wake is not None:
            waiter = loop.create_task(wake.wait())
            waiter.add_done_callback(lambda _: _resolve(future))
        try:
            await future
        finally:
            handle.cancel()
            if waiter is not None:
                waiter.cancel()
        return not (wake is not None and wake.is_set())

    async def ticks(
        self, period_s: float, *, start_s: float | None = None, until: asyncio.Event | None = None
    ) -> AsyncIterator[Tick]:
        """Ticks at ``start_s + k * period_s``; a tick more than one period late skips ahead
        to the next future deadline and reports how many were missed. Once ``until`` is set
        the ticks end at once, mid-period: a stop does not wait for the next deadline."""
        if not period_s > 0.0:
            raise ValueError(f"period_s = {period_s!r}: must be > 0")
        start = self.now_s() if start_s is None else start_s
        index = 0
        while True:
            deadline = start + index * period_s
            if not await self.sleep_until(deadline, wake=until):
                return
            now = self.now_s()
            missed = 0
            if now - deadline >= period_s:
                missed = int((now - deadline) // period_s)
                index += missed
                deadline = start + index * period_s
            yield Tick(index=index, deadline_s=deadline, lateness_s=now - deadline, missed=missed)
            index += 1


def _resolve(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)
