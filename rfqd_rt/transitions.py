"""What the dynamics model learns from, without the model (and without torch).

:class:`Transitions` are model-step transitions, :func:`execution_transitions` cuts them
from one execution's states, :class:`TrainReport` says how a retraining went. They live
apart from :mod:`rfqd_rt.model` so that the runtime, the replay buffer and the variants
without a model never import torch (about 1 s of a run's start on this machine).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfqd_rt.config import ControllerConfig
from rfqd_rt.controller import step_actions
from rfqd_rt.state import STATE_DIM

__all__ = ["ACTION_DIM", "TrainReport", "Transitions", "execution_transitions"]

ACTION_DIM = 24


@dataclass(frozen=True, slots=True)
class Transitions:
    """Model-step transitions: ``states[i]`` under ``actions[i]`` became ``next_states[i]``."""

    states: np.ndarray  # (n, 37)
    actions: np.ndarray  # (n, 24)
    next_states: np.ndarray  # (n, 37)

    def __post_init__(self) -> None:
        n = len(self.states)
        if (
            self.states.shape != (n, STATE_DIM)
            or self.next_states.shape != (n, STATE_DIM)
            or self.actions.shape != (n, ACTION_DIM)
        ):
            raise ValueError(
                f"transitions: shapes {self.states.shape}, {self.actions.shape}, "
                f"{self.next_states.shape}; need (n, {STATE_DIM}), (n, {ACTION_DIM}), "
                f"(n, {STATE_DIM})"
            )

    def __len__(self) -> int:
        return len(self.states)


@dataclass(frozen=True, slots=True)
class TrainReport:
    transitions: int
    epochs: int
    train_nll: float  # mean per output dimension, normalised space, last epoch
    holdout_mse: float  # normalised space, at the best epoch
    holdout_nll: float  # at the best epoch (the one kept)
    holdout_nll_before: float  # of the weights before this training
    duration_s: float


def execution_transitions(
    tick_states: np.ndarray,
    genotype: np.ndarray,
    controller: ControllerConfig,
    *,
    control_hz: float,
    step_hz: float,
) -> Transitions:
    """The model-step transitions of one execution from its states at every control tick.

    ``tick_states`` (ticks + 1, 37) holds the state at each tick and at the end; model step
    ``k`` goes from tick ``k*r`` to tick ``(k+1)*r`` (``r`` ticks per step). A preempted
    execution yields its complete steps only.
    """
    r = round(control_hz / step_hz)
    steps = (len(tick_states) - 1) // r
    if steps <= 0:
        empty = np.empty((0, STATE_DIM))
        return Transitions(empty, np.empty((0, ACTION_DIM)), empty)
    actions = step_actions(
        genotype, controller, control_hz=control_hz, step_hz=step_hz, steps=steps
    )[0]
    at_steps = tick_states[: steps * r + 1 : r]
    return Transitions(at_steps[:-1].copy(), actions, at_steps[1:].copy())
