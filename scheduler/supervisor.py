"""Who may run the robot now: the operator's pause and stop, the watchdog's halts and
preemptions, as one state machine (:class:`Supervisor`).

::

    RUNNING --pause--> PAUSED --resume--> RUNNING
    RUNNING | PAUSED --halt(verdict)--> HALTED --resume--> RUNNING
    any --stop(reason)--> STOPPING                      (final: the run ends)

A halt is a safety stop: the robot stands until the operator resumes (or, with
``watchdog.halt_on_stop = false``, the run ends). A pause while halted leaves the run halted
(one resume ends both). Preemption is beside the states: it aborts the controller running
now, for a cause (leaving the exploration zone, tipping), and every transition out of
RUNNING preempts too. The executor waits in :meth:`Supervisor.wait_while_held` and learns
of a preemption from :attr:`Supervisor.preempt` (the event :func:`execute_controller` stops
on). Single-threaded: the loop's.
"""

from __future__ import annotations

import asyncio
import enum

from scheduler.watchdog import SafetyCause, SafetyVerdict

__all__ = ["Supervision", "Supervisor"]


class Supervision(enum.Enum):
    RUNNING = "running"
    PAUSED = "paused"  # the operator's pause: stand until resume
    HALTED = "halted"  # a safety stop: stand until resume
    STOPPING = "stopping"  # the run ends after standing the robot


class Supervisor:
    """The run's supervision state (module docstring)."""

    def __init__(self) -> None:
        self.state = Supervision.RUNNING
        self.halt: SafetyVerdict | None = None  # why, while HALTED
        self.stop_reason: str | None = None  # why, once STOPPING
        self.preempt = asyncio.Event()  # abort the running controller
        self._wake = asyncio.Event()  # resume, stop: wake a held executor
        self.preempted_at_s: float | None = None  # when the running controller was preempted
        self.preempted_for = SafetyCause.NONE  # and for what

    @property
    def held(self) -> bool:
        """The executor may not start anything (paused, halted or stopping)."""
        return self.state is not Supervision.RUNNING

    # -- transitions ---------------------------------------------------------------------------

    def stop(self, reason: str) -> None:
        """End the run (the first reason stays)."""
        if self.stop_reason is None:
            self.stop_reason = reason
        self.state = Supervision.STOPPING
        self.preempt.set()
        self._wake.set()

    def pause(self) -> None:
        if self.state is Supervision.RUNNING:
            self.state = Supervision.PAUSED
        self.preempt.set()

    def resume(self) -> bool:
        """Back to RUNNING from a pause or a halt; True if it ended a halt."""
        if self.state is Supervision.STOPPING:
            return False
        was_halted = self.state is Supervision.HALTED
        self.state = Supervision.RUNNING
        self.halt = None
        self._wake.set()
        return was_halted

    def halt_for(self, verdict: SafetyVerdict) -> bool:
        """A safety stop, unless already halted or stopping; True if it took effect."""
        if self.state in (Supervision.HALTED, Supervision.STOPPING):
            return False
        self.state = Supervision.HALTED
        self.halt = verdict
        self.preempt.set()
        return True

    def preempt_for(self, cause: SafetyCause, now_s: float) -> bool:
        """Abort the running controller for ``cause``, unless already aborted; True if so."""
        if self.preempt.is_set():
            return False
        self.preempted_at_s = now_s
        self.preempted_for = cause
        self.preempt.set()
        return True

    # -- the executor's side -------------------------------------------------------------------

    def start_execution(self) -> None:
        """A controller starts: no preemption yet."""
        self.preempt.clear()
        self.preempted_at_s = None
        self.preempted_for = SafetyCause.NONE

    async def wait_while_held(self) -> None:
        """Return once RUNNING again or STOPPING."""
        self._wake.clear()
        while self.state in (Supervision.PAUSED, Supervision.HALTED):
            await self._wake.wait()
            self._wake.clear()
