"""Structured concurrency with readable failures.

Every task the runtime starts belongs to an :func:`owned_tasks` group: the group's body
cannot finish before its tasks, and a failure in any of them cancels the others. Python's
``asyncio.TaskGroup`` reports failures as an ``ExceptionGroup`` even when there is only
one; this wrapper re-raises a lone failure as itself, so callers (and users) see
``NoMocapError: ...`` rather than ``ExceptionGroup: unhandled errors in a TaskGroup``.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

__all__ = ["owned_tasks"]


@contextlib.asynccontextmanager
async def owned_tasks() -> AsyncIterator[asyncio.TaskGroup]:
    """An ``asyncio.TaskGroup`` whose single failure propagates unwrapped."""
    try:
        async with asyncio.TaskGroup() as group:
            yield group
    except BaseExceptionGroup as failures:
        leaves = failures.exceptions
        if len(leaves) == 1 and not isinstance(leaves[0], BaseExceptionGroup):
            raise leaves[0] from None
        raise
