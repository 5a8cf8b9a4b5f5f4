"""``rfqd-rt calibrate``: measure the learner's cost model on this machine.

Times what the learner node does, as it does it (one torch thread unless
``model.threads`` says otherwise, the configured ensemble): whole slices of QD in
imagination (propose, roll out, judge) at two batch sizes, which give the fixed and the
per-controller cost of a rollout, and retrainings of a few epochs, which give the cost per
transition and epoch. Prints the ``[learner]`` keys as TOML, medians of ``repeats`` runs,
to paste into a config (see :mod:`rfqd_rt.compute_cost` for how they are used).
"""

from __future__ import annotations

import dataclasses
import socket
import statistics
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np

from rfqd_rt.compute_cost import trained_transitions
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.state import STATE_DIM
from rfqd_rt.transitions import Transitions

__all__ = ["Calibration", "calibrate", "fit_slice_cost"]


@dataclasses.dataclass(frozen=True, slots=True)
class Calibration:
    """The cost model's constants, and the medians they were fitted to."""

    train_s_per_sample_epoch: float
    rollout_s_per_call: float
    rollout_s_per_candidate: float
    threads: int
    slices: tuple[tuple[int, float], tuple[int, float]]  # (batch, median s) small, large
    train_s: float  # median s of one retraining
    trained_samples: int  # transitions x epochs of that retraining

    def toml(self, config: ExperimentConfig) -> str:
        m = config.model
        return (
            f"[learner]  # rfqd-rt calibrate on {socket.gethostname()}: ensemble {m.members} x "
            f"{m.hidden_layers} x {m.hidden_units}, {self.threads} torch thread(s)\n"
            f"train_s_per_sample_epoch = {self.train_s_per_sample_epoch:.3g}\n"
            f"rollout_s_per_call = {self.rollout_s_per_call:.3g}\n"
            f"rollout_s_per_candidate = {self.rollout_s_per_candidate:.3g}\n"
        )


def fit_slice_cost(small: tuple[int, float], large: tuple[int, float]) -> tuple[float, float]:
    """``(rollout_s_per_call, rollout_s_per_candidate)``: the line through two timed slices
    ``(batch, seconds)``. A slope that timing noise made zero or negative is floored at
    1 ns per candidate, and the intercept at 0 (a cost is never negative)."""
    (n_small, t_small), (n_large, t_large) = small, large
    if not n_large > n_small:
        raise ValueError(f"batches {n_small} and {n_large}: the second must be larger")
    per_candidate = max((t_large - t_small) / (n_large - n_small), 1e-9)
    return max(t_small - n_small * per_candidate, 0.0), per_candidate


def _transitions(n: int, rng: np.random.Generator) -> Transitions:
    """Robot-like rows: small states with the heading's cosine at 1 (speed does not
    depend on the values)."""
    states = rng.normal(size=(n, STATE_DIM)) * 0.1
    states[:, 3], states[:, 4] = 1.0, 0.0
    next_states = states + rng.normal(size=(n, STATE_DIM)) * 0.01
    next_states[:, 3], next_states[:, 4] = 1.0, 0.0
    return Transitions(states, rng.random((n, 24)), next_states)


def _median_s(run: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def calibrate(
    config: ExperimentConfig, *, repeats: int = 5, transitions: int = 4000, out: TextIO | None
) -> Calibration:
    """Measure the cost model's constants for ``config``'s model on this machine."""
    import torch

    from rfqd_rt.archive import UnstructuredArchive
    from rfqd_rt.learning import ModelLearner
    from rfqd_rt.qd import make_archive

    threads = config.model.threads or 1
    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    real = make_archive(config)
    for _ in range(200):
        real.add(rng.random(24), -rng.random(), rng.uniform(-0.4, 0.4, 2), np.zeros(1))
    epochs = 3
    quick = dataclasses.replace(config.model, max_epochs=epochs, patience=epochs + 1)
    trained = dataclasses.replace(config, model=quick)
    learner = ModelLearner(trained, lambda: real)
    data = _transitions(transitions, rng)
    if out is not None:
        print(f"training {epochs} epochs on {transitions} transitions, {repeats} times...",
              file=out, flush=True)  # fmt: skip
    train_s = _median_s(lambda: learner.model.train(data, np.random.default_rng(1)), repeats)
    learner.imagination.resync(real, data.states[0])

    def slice_s(batch: int) -> float:
        learner.imagination.batch_size = batch
        for _ in range(3):  # past the re-prediction of the real elites, into variation
            learner.imagination.step()
        return _median_s(learner.imagination.step, repeats)

    if out is not None:
        print("timing slices of imagination...", file=out, flush=True)
    small, large = 64, 256
    t_small, t_large = slice_s(small), slice_s(large)
    per_call, per_candidate = fit_slice_cost((small, t_small), (large, t_large))
    assert isinstance(real, UnstructuredArchive)
    # Per transition trained on: with model.mirror_augment every epoch also runs over the
    # mirror images, which the cost model counts too (compute_cost.trained_transitions).
    samples = trained_transitions(config, transitions) * epochs
    return Calibration(
        train_s_per_sample_epoch=train_s / samples,
        rollout_s_per_call=per_call,
        rollout_s_per_candidate=per_candidate,
        threads=threads,
        slices=((small, t_small), (large, t_large)),
        train_s=train_s,
        trained_samples=samples,
    )
