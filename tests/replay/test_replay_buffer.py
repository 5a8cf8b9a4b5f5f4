"""replay.buffer: FIFO policy, order, provenance and state round-trip."""

from __future__ import annotations

import numpy as np
import pytest

from replay.buffer import TransitionBuffer
from rfqd_rt.model import Transitions


def execution(n: int, value: float) -> Transitions:
    return Transitions(
        np.full((n, 37), value), np.full((n, 24), value), np.full((n, 37), value + 0.5)
    )


def test_keeps_everything_until_full_in_order() -> None:
    buffer = TransitionBuffer(100)
    buffer.add(execution(50, 1.0), execution=0)
    buffer.add(execution(30, 2.0), execution=1)
    assert len(buffer) == 80
    t = buffer.transitions()
    assert t.states[:50, 0].tolist() == [1.0] * 50
    assert t.states[50:, 0].tolist() == [2.0] * 30
    assert buffer.executions().tolist() == [0] * 50 + [1] * 30


def test_drops_the_oldest_first_when_full() -> None:
    buffer = TransitionBuffer(100)
    for i in range(5):
        buffer.add(execution(30, float(i)), execution=i)
    assert len(buffer) == 100
    assert buffer.total_added == 150
    # The newest 100 remain: the last 10 of execution 1, then executions 2, 3, 4.
    assert buffer.executions().tolist() == [1] * 10 + [2] * 30 + [3] * 30 + [4] * 30
    np.testing.assert_array_equal(
        buffer.transitions().states[:, 0], buffer.executions().astype(float)
    )


def test_an_execution_larger_than_the_buffer_keeps_its_newest_part() -> None:
    buffer = TransitionBuffer(10)
    t = execution(25, 0.0)
    t.states[:, 0] = np.arange(25)
    buffer.add(t, execution=7)
    np.testing.assert_array_equal(buffer.transitions().states[:, 0], np.arange(15, 25))


def test_returns_copies() -> None:
    buffer = TransitionBuffer(10)
    buffer.add(execution(5, 1.0), execution=0)
    buffer.transitions().states[:] = 9.0
    assert buffer.transitions().states[0, 0] == 1.0


def test_state_round_trip() -> None:
    buffer = TransitionBuffer(70)
    for i in range(4):
        buffer.add(execution(25, float(i)), execution=i)
    copy = TransitionBuffer.from_state(buffer.state())
    for a, b in zip(
        (buffer.transitions().states, buffer.transitions().next_states, buffer.executions()),
        (copy.transitions().states, copy.transitions().next_states, copy.executions()),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    assert copy.total_added == buffer.total_added == 100


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="capacity"):
        TransitionBuffer(0)
    bad = execution(3, 1.0)
    bad.states[1, 4] = np.nan
    buffer = TransitionBuffer(10)
    with pytest.raises(ValueError, match="states contain NaN"):
        buffer.add(bad, execution=0)
    assert len(buffer) == 0
