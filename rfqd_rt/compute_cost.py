"""What a learner job costs in simulated time: the cost model of ``[learner]``.

In simulation the learner's compute is part of simulated time (see
:mod:`scheduler.learner.client`): a job started at simulated time ``t`` delivers its result
at ``t + cost``. With ``learner.cost = "modelled"`` the cost is a deterministic function of
the job's size, so a run is reproducible from its seed at any speed:

- a retraining: ``job_overhead + train_s_per_sample_epoch x transitions x epochs`` (the
  epochs are the training's own, known when it ends; it is deterministic too), the
  transitions counted as trained on: the buffer's times the images trained on, twice with
  ``model.mirror_augment``, four times with ``model.turn_augment``, 8 times with both (each
  epoch also runs over every image; charged as one, a mirrored run got half its training
  compute for free), or ``model.images_per_epoch`` times if fewer (an epoch then runs over
  that many images' worth of rows drawn from all of them);
- one slice of imagination: ``job_overhead + rollout_s_per_call + rollout_s_per_candidate x
  imagination.batch_size`` (always charged as a full batch, even the last slice of a
  re-prediction, so that its cost is known when it starts);
- one selection (the BSP's shortlist re-predicted from the robot's state): ``job_overhead +
  rollout_s_per_call + rollout_s_per_candidate x imagination.shortlist``;
- a tip check before recovery (its elites predicted from the robot's state): the same with
  the number of elites asked about;
- adopting a model, a commit or any other bookkeeping job: ``job_overhead``.

With ``"measured"`` it is the job's wall duration on the learner. Either is multiplied by
``learner.compute_scale`` (1: this machine; > 1: a slower robot computer; < 1: a faster
one). ``rfqd-rt calibrate`` measures the constants on the current machine.
"""

from __future__ import annotations

from rfqd_rt.config import ExperimentConfig
from rfqd_rt.symmetry import images_per_epoch, training_images

__all__ = [
    "selection_cost_s",
    "slice_cost_s",
    "tip_check_cost_s",
    "trained_transitions",
    "training_cost_s",
    "unit_cost_s",
]


def unit_cost_s(config: ExperimentConfig) -> float:
    """A bookkeeping job (adopt, commit): the fixed overhead, unscaled (s)."""
    return config.learner.job_overhead_s


def trained_transitions(config: ExperimentConfig, transitions: int) -> int:
    """What an epoch of a retraining on ``transitions`` of the buffer runs over."""
    m = config.model
    images = len(training_images(mirror=m.mirror_augment, turns=m.turn_augment))
    return transitions * images_per_epoch(images, m.images_per_epoch)


def training_cost_s(config: ExperimentConfig, *, transitions: int, epochs: int) -> float:
    """A retraining on ``transitions`` of the buffer that ran ``epochs`` epochs, unscaled (s)."""
    c = config.learner
    trained = trained_transitions(config, transitions)
    return c.job_overhead_s + c.train_s_per_sample_epoch * trained * epochs


def _rollout_cost_s(config: ExperimentConfig, candidates: int) -> float:
    c = config.learner
    return c.job_overhead_s + c.rollout_s_per_call + c.rollout_s_per_candidate * candidates


def slice_cost_s(config: ExperimentConfig) -> float:
    """One slice of QD in imagination (a full batch), unscaled (s)."""
    return _rollout_cost_s(config, config.imagination.batch_size)


def selection_cost_s(config: ExperimentConfig) -> float:
    """One BSP selection with its shortlist re-predicted, unscaled (s)."""
    return _rollout_cost_s(config, config.imagination.shortlist)


def tip_check_cost_s(config: ExperimentConfig, elites: int) -> float:
    """Predicting ``elites`` recovery controllers from the robot's state, unscaled (s)."""
    return _rollout_cost_s(config, elites)
