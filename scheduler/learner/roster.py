"""Which learners are up, and the one sync out to them: the learner client's bookkeeping.

A daemon gives its session to one learner at a time by sending it a *sync* (the whole state
to start from). :class:`LearnerRoster` keeps what that needs on the wall clock: the
learners whose liveliness token is up, when each was last sent a sync, how many of its
syncs in a row went unanswered, and the sync out now with its wait. It holds no bus, no
loop and no jobs: :class:`scheduler.learner.client.LearnerClient` decides what to do (sync
a learner, call it lost) and tells the roster; the rules of *whom* to try and *how long*
to wait live here, testable with plain numbers for the wall clock.

The rules:

- several learners up take turns: the next is the one sent a sync longest ago (never
  first, then by name);
- a sync waits ``learner.connect_timeout_s``, doubled for each of that learner's syncs
  unanswered before it, up to 16 times: a learner slower to answer than the timeout (15 s
  measured beside a test suite, most of it its first torch work) is still adopted in the
  end, not superseded by a new sync forever;
- after a loss, an unused learner is sent a sync at most once per
  ``learner.connect_timeout_s``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["MAX_SYNC_DOUBLINGS", "LearnerRoster"]

MAX_SYNC_DOUBLINGS = 4  # a learner's sync waits at most 2**4 = 16 x learner.connect_timeout_s


@dataclass
class LearnerRoster:
    """The learners up and the sync out to one of them (module docstring).

    Args:
        connect_timeout_s: ``learner.connect_timeout_s``, the first wait for a sync's
            answer and the least time between two syncs while lost.
    """

    connect_timeout_s: float
    present: set[str] = field(default_factory=set)  # liveliness token up
    syncing: str | None = None  # the learner whose sync is out, unanswered
    sync_started_wall_s: float = 0.0  # when the latest sync went out (monotonic)
    sync_timeout_s: float = 0.0  # how long the sync out now is waited for
    _tried_wall_s: dict[str, float] = field(default_factory=dict)
    _misses: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.connect_timeout_s > 0:
            raise ValueError(f"connect_timeout_s must be > 0, got {self.connect_timeout_s}")
        self.sync_timeout_s = self.connect_timeout_s

    def came_up(self, name: str) -> None:
        """Its liveliness token appeared."""
        self.present.add(name)

    def went(self, name: str) -> None:
        """Its liveliness token went (its process died, or its host left the bus)."""
        self.present.discard(name)

    def next_to_try(self) -> str | None:
        """The learner to sync next: of those up, the one sent a sync longest ago (None: none
        is up, or a sync is out already)."""
        if self.syncing is not None or not self.present:
            return None
        return min(sorted(self.present), key=lambda n: self._tried_wall_s.get(n, 0.0))

    def sync_sent(self, name: str, now_wall_s: float) -> float:
        """A sync went out to ``name`` at ``now_wall_s``.

        Returns:
            How long it is waited for: the connect timeout doubled per unanswered sync of
            ``name`` before it, at most ``2**MAX_SYNC_DOUBLINGS`` times.
        """
        self.syncing = name
        self.sync_started_wall_s = now_wall_s
        self._tried_wall_s[name] = now_wall_s
        misses = min(self._misses.get(name, 0), MAX_SYNC_DOUBLINGS)
        self.sync_timeout_s = self.connect_timeout_s * 2**misses
        return self.sync_timeout_s

    def sync_answered(self, name: str) -> None:
        """``name`` answered its sync: its next sync waits the plain timeout again."""
        self.syncing = None
        self._misses.pop(name, None)

    def sync_dropped(self) -> None:
        """The sync out was dropped (the learner was lost, or it refused): not a miss."""
        self.syncing = None

    def sync_missed(self) -> str | None:
        """The sync out went unanswered for its wait: counted against its learner.

        Returns:
            The learner it was out to (None: no sync was out).
        """
        name, self.syncing = self.syncing, None
        if name is not None:
            self._misses[name] = self._misses.get(name, 0) + 1
        return name

    def stuck(self, now_wall_s: float) -> bool:
        """A sync is out and has waited longer than its wait."""
        waited_s = now_wall_s - self.sync_started_wall_s
        return self.syncing is not None and waited_s > self.sync_timeout_s

    def retry_due(self, now_wall_s: float) -> bool:
        """No sync out, and the latest went out at least the connect timeout ago."""
        waited_s = now_wall_s - self.sync_started_wall_s
        return self.syncing is None and waited_s >= self.connect_timeout_s
