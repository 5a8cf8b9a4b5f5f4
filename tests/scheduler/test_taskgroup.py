"""scheduler.runtime.taskgroup: a lone failure surfaces as itself, several as a group."""

from __future__ import annotations

import asyncio

import pytest

from scheduler.runtime.clock import TimeOnlyWorld, run_simulated
from scheduler.runtime.taskgroup import owned_tasks


def test_lone_failure_is_unwrapped_and_siblings_are_cancelled() -> None:
    cancelled = []

    async def sibling() -> None:
        try:
            await asyncio.sleep(100)
        except asyncio.CancelledError:
            cancelled.append(True)
            raise

    async def main() -> None:
        async with owned_tasks() as tasks:
            tasks.create_task(sibling())
            await asyncio.sleep(1)
            raise KeyError("boom")

    with pytest.raises(KeyError, match="boom"):
        run_simulated(main, TimeOnlyWorld())
    assert cancelled == [True]


def test_several_failures_stay_grouped() -> None:
    async def fail(exc: Exception) -> None:
        await asyncio.sleep(1)
        raise exc

    async def main() -> None:
        async with owned_tasks() as tasks:
            tasks.create_task(fail(KeyError("a")))
            tasks.create_task(fail(ValueError("b")))

    with pytest.raises(ExceptionGroup) as info:
        run_simulated(main, TimeOnlyWorld())
    assert {type(e) for e in info.value.exceptions} == {KeyError, ValueError}
