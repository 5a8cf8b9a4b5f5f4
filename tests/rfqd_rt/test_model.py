"""rfqd_rt.model: the ensemble learns, normalises, disagrees off-data, saves safely."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rfqd_rt.config import ControllerConfig, ModelConfig
from rfqd_rt.model import (
    OUTPUT_DIM,
    ProbabilisticEnsemble,
    Transitions,
    execution_transitions,
    model_targets,
)
from rfqd_rt.state import INVARIANT_DIM, join_state, split_state

# The synthetic systems below have no left-right symmetry: their mirror images would be
# wrong data, so these ensembles train without them (the mirror test turns them on).
SMALL = ModelConfig(
    hidden_units=64, max_epochs=60, patience=8, batch_size=128, learning_rate=3e-3,
    mirror_augment=False,
)  # fmt: skip


def ensemble(config: ModelConfig = SMALL, seed: int = 0) -> ProbabilisticEnsemble:
    return ProbabilisticEnsemble(config, ControllerConfig(), control_hz=50.0, seed=seed)


def linear_system(n: int, rng: np.random.Generator, system_seed: int = 0) -> Transitions:
    """inv' = inv + A inv + B a: a known linear system on the invariant state, pose fixed;
    ``A`` and ``B`` come from ``system_seed``, the ``n`` points from ``rng``."""
    system = np.random.default_rng(system_seed)
    A = system.normal(0.0, 0.05, (INVARIANT_DIM, INVARIANT_DIM))
    B = system.normal(0.0, 0.05, (INVARIANT_DIM, 24))
    inv = rng.normal(0.0, 1.0, (n, INVARIANT_DIM))
    actions = rng.normal(0.0, 1.0, (n, 24))
    pose = np.zeros((n, 3))
    return Transitions(
        join_state(pose, inv), actions, join_state(pose, inv + inv @ A.T + actions @ B.T)
    )


def test_learns_a_linear_system_far_below_the_data_variance() -> None:
    rng = np.random.default_rng(0)
    data = linear_system(4000, rng)
    model = ensemble()
    report = model.train(data, rng)
    assert report.holdout_nll < report.holdout_nll_before
    test = linear_system(500, np.random.default_rng(100))  # the same A and B, fresh points
    assert not {s.tobytes() for s in test.states} & {s.tobytes() for s in data.states}
    truth = model_targets(test.states, test.next_states)[:, 3:]
    mean, _ = model.predict(test.states, test.actions)
    error = ((mean.mean(axis=0)[:, 3:] - truth) ** 2).mean()
    assert error < 0.05 * truth.var(axis=0).mean()


def test_normalisation_round_trips() -> None:
    rng = np.random.default_rng(1)
    model = ensemble()
    model.train(linear_system(500, rng), rng)
    y = torch.as_tensor(rng.normal(size=(7, OUTPUT_DIM)), dtype=torch.float32)
    torch.testing.assert_close(model.denormalize_outputs(model.normalize_outputs(y)), y)
    assert not torch.allclose(model.normalize_outputs(y), y)  # it does something


def test_disagreement_is_larger_far_from_the_data() -> None:
    rng = np.random.default_rng(2)
    data = linear_system(3000, rng)
    model = ensemble()
    model.train(data, rng)
    near = data.states[:300]
    pose, inv = split_state(near)
    far = join_state(pose, inv * 25.0)
    spread_near = model.predict(near, data.actions[:300])[0].std(axis=0).mean()
    spread_far = model.predict(far, data.actions[:300] * 25.0)[0].std(axis=0).mean()
    assert spread_far > 5 * spread_near


def test_save_and_load_give_identical_predictions() -> None:
    rng = np.random.default_rng(3)
    data = linear_system(1000, rng)
    model = ensemble()
    model.train(data, rng)
    blob = model.to_bytes()
    copy = ensemble(seed=99)  # different initial weights
    copy.load_bytes(blob)
    np.testing.assert_array_equal(
        model.predict(data.states, data.actions)[0], copy.predict(data.states, data.actions)[0]
    )
    genotypes = rng.random((5, 24))
    a, b = model.rollout(data.states[0], genotypes), copy.rollout(data.states[0], genotypes)
    np.testing.assert_array_equal(a.descriptors, b.descriptors)
    assert copy.version == model.version == 1
    # The optimiser state travels too: one more identical training gives identical weights.
    model.train(data, np.random.default_rng(5))
    copy.train(data, np.random.default_rng(5))
    np.testing.assert_allclose(
        model.predict(data.states, data.actions)[0],
        copy.predict(data.states, data.actions)[0],
        atol=1e-5,
    )


def test_weights_are_not_pickled_and_bad_blobs_are_refused() -> None:
    blob = ensemble().to_bytes()
    assert b"pickle" not in blob
    assert blob[8:9] == b"{"  # a safetensors JSON header, not a pickle stream
    with pytest.raises(ValueError, match="not a readable safetensors blob"):
        ensemble().load_bytes(b"\x80\x04junk")
    other = ProbabilisticEnsemble(ModelConfig(hidden_units=32), ControllerConfig(), control_hz=50.0)
    with pytest.raises(ValueError, match="does not match this model"):
        other.load_bytes(blob)


def test_training_on_the_robots_own_transitions_lowers_holdout_nll(robot_transitions) -> None:
    model = ensemble()
    report = model.train(robot_transitions, np.random.default_rng(0))
    assert report.transitions == len(robot_transitions) == 600
    assert report.holdout_nll < report.holdout_nll_before - 0.5
    # Warm start: a second training starts from the trained weights, so it begins far lower.
    again = model.train(robot_transitions, np.random.default_rng(1))
    assert again.holdout_nll_before < report.holdout_nll_before - 0.5


def test_rollout_is_batched_over_candidates_and_members(robot_transitions) -> None:
    model = ensemble()
    model.train(robot_transitions, np.random.default_rng(0))
    genotypes = np.random.default_rng(4).random((9, 24))
    rollout = model.rollout(robot_transitions.states[0], genotypes, keep_trajectories=True)
    assert rollout.descriptors.shape == (9, 2)
    assert rollout.member_descriptors.shape == (4, 9, 2)
    assert rollout.trajectories.shape == (4, 9, 51, 3)
    np.testing.assert_allclose(rollout.trajectories[:, :, 0], 0.0)  # starts at the origin
    np.testing.assert_allclose(rollout.descriptors, rollout.member_descriptors.mean(axis=0))
    assert np.all(rollout.disagreement >= 0.0)
    assert np.all((-np.pi <= rollout.fitness) & (rollout.fitness <= 0.0))
    one = model.rollout(robot_transitions.states[0], genotypes[3:4])
    np.testing.assert_allclose(one.descriptors[0], rollout.descriptors[3], atol=1e-6)


def test_rollout_reports_the_largest_predicted_tilt_start_included(robot_transitions) -> None:
    model = ensemble()
    model.train(robot_transitions, np.random.default_rng(0))
    genotypes = np.random.default_rng(4).random((5, 24))
    start = robot_transitions.states[0].copy()
    upright = model.rollout(start, genotypes).max_tilt_rad
    assert upright.shape == (5,)
    assert np.all(upright >= 0.0)
    start[6] = 0.7  # pitched 0.7 rad at the start (state layout: 5 roll, 6 pitch)
    pitched = model.rollout(start, genotypes).max_tilt_rad
    assert np.all(pitched >= 0.7 - 1e-6)


def test_execution_transitions_take_every_fifth_tick() -> None:
    rng = np.random.default_rng(6)
    ticks = rng.normal(size=(251, 37))
    t = execution_transitions(
        ticks, rng.random(24), ControllerConfig(), control_hz=50.0, step_hz=10.0
    )
    assert len(t) == 50
    np.testing.assert_array_equal(t.states[1], ticks[5])
    np.testing.assert_array_equal(t.next_states[-1], ticks[250])
    short = execution_transitions(
        ticks[:23], rng.random(24), ControllerConfig(), control_hz=50.0, step_hz=10.0
    )
    assert len(short) == 4  # a preempted execution keeps its complete steps


def test_targets_are_in_the_heading_frame() -> None:
    pose = np.array([[1.0, 2.0, np.pi / 2]])  # facing +y
    inv = np.zeros((1, INVARIANT_DIM))
    moved = np.array([[1.0, 2.1, np.pi / 2 + 0.2]])  # 10 cm forward, turned 0.2 rad
    y = model_targets(join_state(pose, inv), join_state(moved, inv))
    np.testing.assert_allclose(y[0, :3], [0.1, 0.0, 0.2], atol=1e-12)


def test_transitions_validate_shapes() -> None:
    with pytest.raises(ValueError, match="transitions: shapes"):
        Transitions(np.zeros((3, 37)), np.zeros((3, 12)), np.zeros((3, 37)))


def test_the_predictive_spread_adds_the_noise_the_model_predicts_to_its_disagreement() -> None:
    # Every step moves the body 2 cm forward, with 1 cm of noise in x and in y, whatever the
    # state or the action: after `steps` independent steps the end point's spread is
    # sqrt(steps x 2 x 1e-4) m, which the members agree on (little disagreement).
    from rfqd_rt.controller import step_actions

    rng = np.random.default_rng(5)
    model = ensemble()
    genotypes = rng.random((200, 24))
    actions = step_actions(
        genotypes, model.controller, control_hz=50.0, step_hz=model.config.step_hz,
        steps=model.steps,
    ).reshape(-1, 24)  # fmt: skip
    n = len(actions)
    inv = np.zeros((n, INVARIANT_DIM))
    noise = rng.normal(0.0, 0.01, (n, 2))
    after = np.column_stack([0.02 + noise[:, 0], noise[:, 1], np.zeros(n)])
    model.train(
        Transitions(join_state(np.zeros((n, 3)), inv), actions, join_state(after, inv)), rng
    )
    start = join_state(np.zeros(3), np.zeros(INVARIANT_DIM))
    plain = model.rollout(start, genotypes[:20])
    assert plain.end_std_m is None
    rollout = model.rollout(start, genotypes[:20], predictive=True)
    np.testing.assert_allclose(rollout.descriptors, plain.descriptors, atol=1e-6)  # same means
    assert rollout.end_std_m is not None
    expected = np.sqrt(model.steps * 2 * 1e-4)
    assert np.median(rollout.end_std_m) == pytest.approx(expected, rel=0.3)
    assert np.all(rollout.end_std_m >= rollout.disagreement)
    assert np.median(rollout.disagreement) < 0.5 * expected


def _drifting_left(n: int, rng: np.random.Generator) -> Transitions:
    """Transitions of a robot rolled to the left (roll +0.1 rad) that always drifts 5 cm
    to its left, whatever it does: what it has never seen is its mirror image."""
    inv = rng.normal(0.0, 0.1, (n, INVARIANT_DIM))
    inv[:, 1] = 0.1  # roll (invariant part: z, roll, pitch, ...)
    pose = np.zeros((n, 3))
    moved = pose.copy()
    moved[:, 1] = 0.05
    return Transitions(join_state(pose, inv), rng.normal(0.0, 0.3, (n, 24)), join_state(moved, inv))


@pytest.mark.parametrize("augment", [True, False])
def test_mirror_augmentation_predicts_the_mirror_image_of_what_was_seen(augment: bool) -> None:
    from dataclasses import replace

    from rfqd_rt.symmetry import mirror_actions, mirror_states

    rng = np.random.default_rng(3)
    model = ensemble(replace(SMALL, mirror_augment=augment, max_epochs=30))
    model.train(_drifting_left(600, rng), rng)
    seen = _drifting_left(200, np.random.default_rng(4))
    dy_seen = model.predict(seen.states, seen.actions)[0].mean(axis=0)[:, 1]
    dy_image = model.predict(mirror_states(seen.states), mirror_actions(seen.actions))[0]
    dy_image = dy_image.mean(axis=0)[:, 1]
    np.testing.assert_allclose(np.median(dy_seen), 0.05, atol=0.01)
    # Without the mirror images the model has no reason to think a robot rolled right
    # drifts right: it extrapolates what it saw.
    expected = -0.05 if augment else 0.05
    assert np.median(dy_image) == pytest.approx(expected, abs=0.02)


def _level_pitch(t: Transitions) -> Transitions:
    """``t`` with the pitch levelled: tilted one way only, so its quarter turns stand apart."""
    states, next_states = t.states.copy(), t.next_states.copy()
    states[:, 6] = next_states[:, 6] = 0.0
    return Transitions(states, t.actions, next_states)


@pytest.mark.parametrize(
    ("augment", "overrides"),
    [
        (True, {"max_epochs": 30}),
        (False, {"max_epochs": 30}),
        # All 8 images at the mirror images' compute: each epoch a fresh 2 images' worth.
        (True, {"mirror_augment": True, "images_per_epoch": 2, "max_epochs": 60}),
    ],
)
def test_turn_augmentation_predicts_the_turned_image_of_what_was_seen(
    augment: bool, overrides: dict[str, object]
) -> None:
    from dataclasses import replace

    from rfqd_rt.symmetry import turn_actions, turn_states

    rng = np.random.default_rng(3)
    model = ensemble(replace(SMALL, turn_augment=augment, **overrides))
    model.train(_level_pitch(_drifting_left(600, rng)), rng)
    seen = _level_pitch(_drifting_left(200, np.random.default_rng(4)))
    # A quarter turn: rolled left becomes pitched, drifting left becomes drifting back.
    mean = model.predict(turn_states(seen.states, 1), turn_actions(seen.actions, 1))[0]
    dx, dy = np.median(mean.mean(axis=0)[:, :2], axis=0)
    if augment:
        assert dx == pytest.approx(-0.05, abs=0.02)
        assert dy == pytest.approx(0.0, abs=0.02)
    else:  # it extrapolates what it saw, not its turned image
        assert dx > -0.02


@pytest.mark.parametrize(("per_epoch", "images"), [(0, 8), (2, 2), (3, 3), (9, 8)])
def test_images_per_epoch_bounds_the_rows_an_epoch_trains_on(per_epoch: int, images: int) -> None:
    from dataclasses import replace

    config = replace(
        SMALL, mirror_augment=True, turn_augment=True, images_per_epoch=per_epoch, max_epochs=2
    )
    model = ensemble(config)
    trained_rows: list[int] = []
    forward = model.net.forward

    def counting(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if torch.is_grad_enabled():  # a training step (the holdout is scored without grad)
            trained_rows.append(x.shape[1])
        return forward(x)

    model.net.forward = counting  # type: ignore[method-assign]
    rng = np.random.default_rng(0)
    report = model.train(_drifting_left(300, rng), rng)
    n_train = 300 - round(300 * SMALL.holdout_fraction)
    assert sum(trained_rows) == report.epochs * n_train * images
