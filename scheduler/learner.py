"""The trainer and the imaginer off the control path (the concurrent schedule).

:class:`ConcurrentLearner` is a task of the session that hands the heavy work elsewhere,
so the event loop (execution, estimator, watchdog) never waits for it:

- **trainer**: when the algorithm's retraining is due, the newest data and the current
  weights go to a *spawned worker process* that trains there
  (:func:`rfqd_rt.algorithm.run_training_job`); the robot keeps using the current model
  meanwhile, and the result is adopted (and imagination re-synced on it) when it is back.
  A process, not a thread: training is thousands of small torch calls, each needing the
  GIL back, and the simulated world's physics holds the GIL in long C calls, so a training
  thread crawls (measured: >30x slower at ``--speed max``). The pool's pipe carries our own
  dataclasses of arrays and bytes between our own processes; nothing is stored or put on the
  bus that way;
- **imaginer**: otherwise, one slice of QD in imagination at a time on the newest model, on
  a worker *thread* (the imagined archive is shared with the executor's ``ask``).

Sharing is guarded by one lock held only for the cheap parts: proposing a batch, judging it
into the imagined archive, adopting a trained model, and the executor's ``ask``/``tell``
(:meth:`ask`, :meth:`tell`, which run on a helper thread so that the loop never blocks on
the lock). Rollouts run without it. Whether this keeps the control timing is measured by
``bench/realtime.py``.

On cancellation (the session ending) the unit in flight is left to finish; :meth:`close`
waits for it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import functools
import multiprocessing
import signal
import sys
import threading
from collections.abc import Callable
from typing import TypeVar

import numpy as np
import torch

from replay.buffer import TransitionBuffer
from rfqd_rt.algorithm import RFQD, Context, Outcome, Plan, TellReport, run_training_job
from rfqd_rt.model import TrainReport

__all__ = ["ConcurrentLearner"]

T = TypeVar("T")

# While the imaginer thread runs Python (archive insertions), the loop thread waits for the
# GIL up to the interpreter's switch interval (5 ms by default) before each control tick;
# 0.5 ms bounds that wait well under a control period. Set for the learner's lifetime only.
_SWITCH_INTERVAL_S = 0.0005


def _trainer_process_init() -> None:
    # The daemon owns shutdown: a Ctrl-C to the process group must not kill the trainer
    # mid-job and break the pool under a clean stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import torch

    torch.set_num_threads(1)  # one core for training, the other for the robot


def _warm_up() -> None:
    """Runs once in the new trainer process so that its imports are done early."""


class ConcurrentLearner:
    """Retrains (in a worker process) and imagines (on a thread) while the loop drives the robot."""

    def __init__(
        self,
        *,
        algorithm: RFQD,
        buffer: TransitionBuffer,
        reference_state: Callable[[], np.ndarray],
        on_trained: Callable[[TrainReport], None] = lambda report: None,
        on_imagined: Callable[[int], None] = lambda kept: None,
    ) -> None:
        self.algorithm = algorithm
        self.buffer = buffer
        self._reference_state = reference_state
        self._on_trained = on_trained
        self._on_imagined = on_imagined
        self._lock = threading.Lock()
        self._worker = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="imaginer")
        self._trainer = concurrent.futures.ProcessPoolExecutor(
            1, mp_context=multiprocessing.get_context("spawn"),
            initializer=_trainer_process_init,
        )  # fmt: skip
        self._caller = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="ask-tell")
        self._new_data = asyncio.Event()
        self._current: asyncio.Future | None = None
        self._saved_runtime: tuple[float, int] | None = None  # switch interval, torch threads
        self.activity: str | None = None  # "training", "adopting", "imagining" or None
        self.trainings = 0
        self.slices = 0

    # -- the executor's side -------------------------------------------------------------------

    async def ask(self, context: Context) -> Plan:
        """``algorithm.ask`` under the lock, without blocking the loop."""
        return await self._on_caller(self._locked(self.algorithm.ask), context)

    async def tell(self, plan: Plan, outcome: Outcome) -> TellReport:
        """``algorithm.tell`` under the lock; wakes the worker (there is new data)."""
        report = await self._on_caller(self._locked(self.algorithm.tell), plan, outcome)
        self._new_data.set()
        return report

    async def locked(self, function: Callable[..., T], *args) -> T:  # type: ignore[no-untyped-def]
        """``function(*args)`` under the lock (e.g. a checkpoint), without blocking the loop."""
        return await self._on_caller(self._locked(function), *args)

    def notify(self) -> None:
        """New transitions (a preempted execution): maybe time to train."""
        self._new_data.set()

    # -- the worker's side ---------------------------------------------------------------------

    def _locked(self, function: Callable[..., T]) -> Callable[..., T]:
        @functools.wraps(function)
        def call(*args, **kwargs):  # type: ignore[no-untyped-def]
            with self._lock:
                return function(*args, **kwargs)

        return call

    async def _on_caller(self, function: Callable[..., T], *args) -> T:  # type: ignore[no-untyped-def]
        """``function(*args)`` on the ask/tell thread, awaited without blocking the loop."""
        return await asyncio.get_running_loop().run_in_executor(self._caller, function, *args)

    @property
    def busy(self) -> bool:
        """True while the trainer or the imaginer is working."""
        return self.activity is not None

    async def _on_worker(
        self,
        activity: str,
        function: Callable[..., T],
        *args,
        pool: concurrent.futures.Executor | None = None,
    ) -> T:  # type: ignore[no-untyped-def]
        loop = asyncio.get_running_loop()
        self._current = loop.run_in_executor(
            pool or self._worker, functools.partial(function, *args)
        )
        self.activity = activity
        try:
            # Shielded: a cancelled session still lets the unit finish (see close()).
            return await asyncio.shield(self._current)
        finally:
            self.activity = None

    def _imagine_slice(self) -> int | None:
        imagination = self.algorithm.imagination
        assert imagination is not None
        with self._lock:
            genotypes = imagination.propose()
            model, reference = imagination.model, imagination.reference_state
        if genotypes is None:
            return None
        rollout = model.rollout(reference, genotypes)
        with self._lock:
            return imagination.insert(genotypes, rollout)

    def _can_imagine(self) -> bool:
        algorithm = self.algorithm
        return (
            algorithm.imagination is not None
            and algorithm.model is not None
            and algorithm.model.trained
        )

    async def run(self) -> None:
        """The learner task: train when due, imagine otherwise, sleep without either.

        Cancelled, it starts nothing new; :meth:`close` waits for what is in flight.
        """
        algorithm = self.algorithm
        self._trainer.submit(_warm_up)  # spawn and import now, not at the first training
        self._saved_runtime = (sys.getswitchinterval(), torch.get_num_threads())
        sys.setswitchinterval(_SWITCH_INTERVAL_S)
        # The trainer process has one core; the imaginer's rollouts get this process's one
        # torch thread, so that the loop thread is never short of a core.
        torch.set_num_threads(algorithm.config.model.threads or 1)
        while True:
            if algorithm.training_due() and len(self.buffer) >= 2:
                job = algorithm.training_job(self.buffer.transitions())
                reference = self._reference_state()
                result = await self._on_worker(
                    "training", run_training_job, algorithm.config, job, pool=self._trainer
                )
                await self._on_worker("adopting", self._locked(algorithm.adopt), result, reference)
                self.trainings += 1
                self._on_trained(result.report)
                continue
            if self._can_imagine():
                kept = await self._on_worker("imagining", self._imagine_slice)
                if kept is not None:
                    self.slices += 1
                    self._on_imagined(kept)
                    await asyncio.sleep(0)  # let the loop run between slices
                    continue
            self._new_data.clear()
            await self._new_data.wait()

    async def close(self) -> None:
        """Wait for the unit of work in flight (if any), then stop the workers (the trainer
        process exits); the loop keeps running meanwhile."""
        if self._current is not None and not self._current.done():
            await asyncio.wait([self._current])
        loop = asyncio.get_running_loop()
        for pool in (self._worker, self._caller, self._trainer):
            await loop.run_in_executor(None, functools.partial(pool.shutdown, cancel_futures=True))
        if self._saved_runtime is not None:
            interval, threads = self._saved_runtime
            sys.setswitchinterval(interval)
            torch.set_num_threads(threads)
            self._saved_runtime = None
