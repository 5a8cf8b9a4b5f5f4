"""scheduler.runtime.clock: simulated time, absolute-deadline ticks, pacing, no wall waits."""

from __future__ import annotations

import asyncio
import math
import threading
import time

import pytest

from scheduler.runtime.clock import (
    LoopClock,
    SimulatedTimeEventLoop,
    TimeOnlyWorld,
    _WorldAdvancingSelector,
    run_simulated,
)


def test_sleep_advances_the_world_not_the_wall() -> None:
    world = TimeOnlyWorld()

    async def main() -> float:
        await asyncio.sleep(3600.0)  # an hour of simulated time
        return asyncio.get_running_loop().time()

    assert run_simulated(main, world) == pytest.approx(3600.0)
    assert world.time_s == pytest.approx(3600.0)


def test_world_steps_round_timers_up_to_the_next_step() -> None:
    world = TimeOnlyWorld(step_s=0.004)

    async def main() -> float:
        await LoopClock().sleep_until(0.021)
        return world.time_s

    assert run_simulated(main, world) == pytest.approx(0.024)


def test_timeouts_run_on_simulated_time() -> None:
    world = TimeOnlyWorld()

    async def main() -> float:
        with pytest.raises(TimeoutError):
            async with asyncio.timeout(2.5):
                await asyncio.Event().wait()
        return world.time_s

    assert run_simulated(main, world) == pytest.approx(2.5)


def test_ticks_are_on_absolute_deadlines_even_when_work_takes_time() -> None:
    world = TimeOnlyWorld(step_s=0.001)
    clock = LoopClock()

    async def main() -> list:
        ticks = []
        async for tick in clock.ticks(0.02, start_s=1.0):
            ticks.append(tick)
            await asyncio.sleep(0.007)  # work that takes a third of the period
            if len(ticks) == 50:
                return ticks
        return ticks

    ticks = run_simulated(main, world)
    assert [t.deadline_s for t in ticks] == pytest.approx([1.0 + 0.02 * i for i in range(50)])
    assert max(t.lateness_s for t in ticks) < 0.001 + 1e-9
    assert all(t.missed == 0 for t in ticks)


def test_a_tick_late_by_more_than_a_period_skips_ahead_and_reports_it() -> None:
    clock = LoopClock()

    async def main() -> list:
        ticks = []
        async for tick in clock.ticks(0.1, start_s=0.0):
            ticks.append(tick)
            if tick.index == 2:
                await asyncio.sleep(0.35)  # overrun: deadlines 0.3, 0.4, 0.5 pass
            if len(ticks) == 5:
                return ticks
        return ticks

    ticks = run_simulated(main, TimeOnlyWorld())
    assert [t.index for t in ticks] == [0, 1, 2, 5, 6]
    assert ticks[3].missed == 2
    assert ticks[3].deadline_s == pytest.approx(0.5)
    assert ticks[3].lateness_s == pytest.approx(0.05)


def test_a_wake_event_ends_a_sleep_and_the_ticks_mid_period() -> None:
    clock = LoopClock()
    wake = asyncio.Event()

    async def set_at(t_s: float) -> None:
        await clock.sleep_until(t_s)
        wake.set()

    async def main() -> tuple[bool, float, bool, list[float], float]:
        waker = asyncio.create_task(set_at(0.013))
        slept = await clock.sleep_until(1.0, wake=wake)  # woken at 0.013, not at 1.0
        woken_s = clock.now_s()
        await waker
        already = await clock.sleep_until(5.0, wake=wake)  # set already: returns at once
        wake.clear()
        waker = asyncio.create_task(set_at(0.077))
        deadlines = [tick.deadline_s async for tick in clock.ticks(0.02, start_s=0.02, until=wake)]
        await waker
        return slept, woken_s, already, deadlines, clock.now_s()

    slept, woken_s, already, deadlines, ended_s = run_simulated(main, TimeOnlyWorld())
    assert (slept, already) == (False, False)
    assert woken_s == pytest.approx(0.013)
    assert deadlines == pytest.approx([0.02, 0.04, 0.06])  # not 0.08: the event came first
    assert ended_s == pytest.approx(0.077)  # the ticks ended when it was set


def test_a_sleep_with_a_wake_event_never_set_ends_at_its_time() -> None:
    clock = LoopClock()

    async def main() -> tuple[bool, float, int]:
        wake = asyncio.Event()
        slept = await clock.sleep_until(0.5, wake=wake)
        now_s = clock.now_s()
        await asyncio.sleep(0)  # the cancelled waiter ends on the loop's next turn
        return slept, now_s, len(asyncio.all_tasks())

    slept, now_s, tasks = run_simulated(main, TimeOnlyWorld())
    assert slept is True
    assert now_s == pytest.approx(0.5)
    assert tasks == 1  # the waiter on the event does not outlive the sleep


def test_concurrent_tasks_interleave_in_time_order() -> None:
    clock = LoopClock()
    events: list[tuple[float, str]] = []

    async def ticker(name: str, period: float, count: int) -> None:
        async for tick in clock.ticks(period, start_s=0.0):
            events.append((clock.now_s(), name))
            if tick.index + 1 == count:
                return

    async def main() -> None:
        async with asyncio.TaskGroup() as tasks:
            tasks.create_task(ticker("fast", 0.02, 50))
            tasks.create_task(ticker("slow", 0.1, 10))

    run_simulated(main, TimeOnlyWorld())
    times = [t for t, _ in events]
    assert times == sorted(times)
    assert sum(1 for _, n in events if n == "fast") == 50
    assert sum(1 for _, n in events if n == "slow") == 10


def test_threads_still_wake_the_simulated_loop() -> None:
    world = TimeOnlyWorld()

    async def main() -> int:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(None, lambda: 42)

    assert run_simulated(main, world) == 42


class FakeInner:
    """A selector stand-in that records how long it was asked to wait, on a fake wall."""

    def __init__(self, wall: list[float]) -> None:
        self.wall = wall
        self.waits: list[float] = []

    def select(self, timeout: float | None):
        self.waits.append(timeout)
        self.wall[0] += timeout or 0.0
        return []


def test_paced_selector_waits_simulated_time_divided_by_speed() -> None:
    wall = [100.0]
    world = TimeOnlyWorld()
    selector = _WorldAdvancingSelector(world, speed=4.0, wall=lambda: wall[0])
    selector._inner = FakeInner(wall)  # type: ignore[assignment]
    selector.select(0.2)
    selector.select(0.2)
    assert selector._inner.waits == pytest.approx([0.05, 0.05])  # type: ignore[attr-defined]
    assert world.time_s == pytest.approx(0.4)


def test_paced_selector_subtracts_the_time_spent_working() -> None:
    wall = [0.0]
    world = TimeOnlyWorld()
    selector = _WorldAdvancingSelector(world, speed=1.0, wall=lambda: wall[0])
    selector._inner = FakeInner(wall)  # type: ignore[assignment]
    selector.select(0.02)
    wall[0] += 0.005  # the loop spent 5 ms computing
    selector.select(0.02)
    assert selector._inner.waits == pytest.approx([0.02, 0.015])  # type: ignore[attr-defined]


def test_paced_selector_re_anchors_instead_of_racing_after_a_stall() -> None:
    wall = [0.0]
    world = TimeOnlyWorld()
    selector = _WorldAdvancingSelector(world, speed=1.0, wall=lambda: wall[0])
    selector._inner = FakeInner(wall)  # type: ignore[assignment]
    selector.select(0.02)
    wall[0] += 5.0  # a 5 s stall
    selector.select(0.02)
    selector.select(0.02)
    assert selector._inner.waits[-1] == pytest.approx(0.02)  # type: ignore[attr-defined]


def test_max_speed_never_waits() -> None:
    wall = [0.0]
    world = TimeOnlyWorld()
    selector = _WorldAdvancingSelector(world, speed=math.inf, wall=lambda: wall[0])
    selector._inner = FakeInner(wall)  # type: ignore[assignment]
    selector.select(10.0)
    assert selector._inner.waits == [0]  # type: ignore[attr-defined]
    assert world.time_s == pytest.approx(10.0)


def test_speed_must_be_positive() -> None:
    with pytest.raises(ValueError, match="speed"):
        SimulatedTimeEventLoop(TimeOnlyWorld(), speed=0.0)


def test_tick_period_must_be_positive() -> None:
    async def main() -> None:
        async for _ in LoopClock().ticks(0.0):
            pass

    with pytest.raises(ValueError, match="period_s"):
        run_simulated(main, TimeOnlyWorld())


def at_hold(loop: SimulatedTimeEventLoop, world: TimeOnlyWorld, past_s: float) -> float:
    """From another thread: wait until the world is past ``past_s`` and the loop has then
    sat at a hold (a held select ended since), and return where the world is.

    Conditions with a generous deadline, never a wall-clock window, so a loaded machine only
    makes it slower."""
    deadline = time.monotonic() + 60.0

    def until(condition) -> None:  # type: ignore[no-untyped-def]
        while not condition():
            assert time.monotonic() < deadline, "the loop never reached the hold"
            time.sleep(0.005)

    until(lambda: world.time_s > past_s)
    held = loop.held_wall_s
    until(lambda: loop.held_wall_s > held)
    return world.time_s


def in_thread(script) -> threading.Thread:  # type: ignore[no-untyped-def]
    thread = threading.Thread(target=script, daemon=True)
    thread.start()
    return thread


def test_a_hold_keeps_the_world_before_its_limit_until_released() -> None:
    world = TimeOnlyWorld(step_s=0.004)
    seen: list[float] = []

    async def main() -> float:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, SimulatedTimeEventLoop)
        hold = loop.hold(1.0)
        loop.call_at(1.0, lambda: seen.append(world.time_s))

        def script() -> None:  # the world waits at the hold, then a thread releases it
            seen.append(at_hold(loop, world, past_s=0.9))
            loop.call_soon_threadsafe(hold.release)

        in_thread(script)
        await asyncio.sleep(2.0)
        return world.time_s

    assert run_simulated(main, world) == pytest.approx(2.0)
    waited, fired = seen
    assert 1.0 - 0.01 < waited < 1.0  # strictly before the limit, within two steps of it
    assert fired == pytest.approx(1.0, abs=0.004)  # the timer at the limit, once released


def test_a_hold_moves_forward_and_several_holds_take_the_earliest() -> None:
    world = TimeOnlyWorld()

    async def main() -> list[float]:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, SimulatedTimeEventLoop)
        first, second = loop.hold(0.5), loop.hold(3.0)
        positions: list[float] = []
        done = asyncio.Event()

        async def watch() -> None:
            await asyncio.sleep(5.0)  # a timer past the holds: the world goes as far as it may
            positions.append(world.time_s)

        def script() -> None:
            positions.append(at_hold(loop, world, past_s=-1.0))
            loop.call_soon_threadsafe(first.move_to, 1.0)
            positions.append(at_hold(loop, world, past_s=0.5))
            loop.call_soon_threadsafe(first.release)
            positions.append(at_hold(loop, world, past_s=1.0))
            loop.call_soon_threadsafe(second.release)
            loop.call_soon_threadsafe(done.set)

        task = asyncio.create_task(watch())
        in_thread(script)
        await done.wait()
        await task
        return positions

    at_first, at_moved, at_second, at_end = run_simulated(main, world)
    assert at_first == pytest.approx(0.5, abs=1e-5)
    assert at_first < 0.5
    assert at_moved == pytest.approx(1.0, abs=1e-5)
    assert at_moved < 1.0
    assert at_second == pytest.approx(3.0, abs=1e-5)
    assert at_second < 3.0
    assert at_end == pytest.approx(5.0)


def test_a_paced_loop_respects_holds_too() -> None:
    world = TimeOnlyWorld()
    seen: list[float] = []

    async def main() -> float:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, SimulatedTimeEventLoop)
        hold = loop.hold(0.05)

        def script() -> None:
            seen.append(at_hold(loop, world, past_s=-1.0))
            loop.call_soon_threadsafe(hold.release)

        in_thread(script)
        await asyncio.sleep(0.1)
        return world.time_s

    assert run_simulated(main, world, speed=100.0) == pytest.approx(0.1)
    assert seen[0] == pytest.approx(0.05, abs=1e-5)
    assert seen[0] < 0.05
