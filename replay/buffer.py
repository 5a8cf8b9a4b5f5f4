"""The replay buffer: every execution's model transitions, bounded in memory.

Policy: a first-in, first-out ring of ``capacity`` transitions. When full, the oldest
transitions are overwritten first. A reset-free robot keeps changing (wear, battery,
floor), so recent data is the most faithful; with the default 200,000 transitions (50 per
5 s execution) the buffer holds the last 4,000 executions, more than a whole session, in
about 60 MB. Each transition remembers the execution it came from.
"""

from __future__ import annotations

import numpy as np

from rfqd_rt.state import STATE_DIM
from rfqd_rt.transitions import ACTION_DIM, Transitions

__all__ = ["TransitionBuffer"]


class TransitionBuffer:
    """FIFO ring of model transitions (see the module docstring)."""

    def __init__(self, capacity: int) -> None:
        if not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity = {capacity!r}: must be an integer >= 1")
        self.capacity = capacity
        self._states = np.empty((capacity, STATE_DIM))
        self._actions = np.empty((capacity, ACTION_DIM))
        self._next = np.empty((capacity, STATE_DIM))
        self._execution = np.empty(capacity, dtype=np.int64)
        self._size = 0
        self._head = 0  # where the next transition goes
        self.total_added = 0

    def __len__(self) -> int:
        return self._size

    def add(self, transitions: Transitions, execution: int) -> None:
        """Append one execution's transitions (the oldest are dropped when full)."""
        n = len(transitions)
        for name, array in (("states", transitions.states), ("actions", transitions.actions),
                            ("next_states", transitions.next_states)):  # fmt: skip
            if not np.all(np.isfinite(array)):
                raise ValueError(f"transitions: {name} contain NaN or infinite values")
        if n >= self.capacity:  # only the newest fit
            transitions = Transitions(
                transitions.states[-self.capacity :], transitions.actions[-self.capacity :],
                transitions.next_states[-self.capacity :],
            )  # fmt: skip
            n = self.capacity
        rows = (self._head + np.arange(n)) % self.capacity
        self._states[rows] = transitions.states
        self._actions[rows] = transitions.actions
        self._next[rows] = transitions.next_states
        self._execution[rows] = execution
        self._head = (self._head + n) % self.capacity
        self._size = min(self.capacity, self._size + n)
        self.total_added += n

    def _order(self) -> np.ndarray:
        """Rows from oldest to newest."""
        if self._size < self.capacity:
            return np.arange(self._size)
        return (self._head + np.arange(self.capacity)) % self.capacity

    def transitions(self) -> Transitions:
        """Everything held, oldest first (copies)."""
        rows = self._order()
        return Transitions(self._states[rows], self._actions[rows], self._next[rows])

    def executions(self) -> np.ndarray:
        """The execution each held transition came from, oldest first."""
        return self._execution[self._order()]

    def newest(self, n: int) -> tuple[Transitions, np.ndarray]:
        """The newest ``n`` held transitions (oldest of them first) and their executions."""
        n = min(max(n, 0), self._size)
        rows = (self._head - n + np.arange(n)) % self.capacity
        return (
            Transitions(self._states[rows], self._actions[rows], self._next[rows]),
            self._execution[rows],
        )

    @property
    def first_row(self) -> int:
        """The global index (counting every row ever added) of the oldest row held."""
        return self.total_added - self._size

    def rows(self, first: int, count: int) -> tuple[Transitions, np.ndarray]:
        """Rows ``first .. first + count - 1`` by global index, and their executions;
        raises ValueError when some are no longer (or not yet) held."""
        if first < self.first_row or first + count > self.total_added or count < 0:
            raise ValueError(
                f"rows {first}..{first + count - 1}: this buffer holds "
                f"{self.first_row}..{self.total_added - 1}"
            )
        offset = first - self.first_row
        order = self._order()[offset : offset + count]
        return (
            Transitions(self._states[order], self._actions[order], self._next[order]),
            self._execution[order],
        )

    def state(self) -> dict[str, np.ndarray | int]:
        t = self.transitions()
        return {
            "capacity": self.capacity, "states": t.states, "actions": t.actions,
            "next_states": t.next_states, "executions": self.executions(),
            "total_added": self.total_added,
        }  # fmt: skip

    @classmethod
    def from_state(cls, state: dict) -> TransitionBuffer:
        buffer = cls(int(state["capacity"]))
        executions = np.asarray(state["executions"], dtype=np.int64)
        t = Transitions(np.asarray(state["states"]), np.asarray(state["actions"]),
                        np.asarray(state["next_states"]))  # fmt: skip
        for execution in np.unique(executions):  # oldest execution first keeps the order
            rows = executions == execution
            buffer.add(
                Transitions(t.states[rows], t.actions[rows], t.next_states[rows]), int(execution)
            )
        buffer.total_added = int(state["total_added"])
        return buffer
