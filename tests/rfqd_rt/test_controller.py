"""rfqd_rt.controller: signal shape, scaling into joint ranges, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rfqd_rt.config import ControllerConfig
from rfqd_rt.controller import (
    GENOTYPE_DIM,
    JOINT_NAMES,
    PeriodicGaitController,
    control_signals,
    crouch_targets,
    joint_target_table,
)

CONFIG = ControllerConfig()
SQUARE = {"samples": 100, "half_width": 0, "sigma": 1.0}  # no smoothing


def signal(amplitude: float, phase: float, duty: float, **kw: float) -> np.ndarray:
    return control_signals(np.array(amplitude), np.array(phase), np.array(duty), **(SQUARE | kw))


def test_square_wave_duty_and_amplitude() -> None:
    s = signal(0.7, 0.0, 0.3)
    assert s.shape == (100,)
    np.testing.assert_array_equal(s[:30], 0.7)
    np.testing.assert_array_equal(s[30:], -0.7)


def test_duty_that_is_not_exact_in_binary_still_counts_whole_samples() -> None:
    # 100 * 0.29 = 28.999999999999996 in floating point.
    assert np.count_nonzero(signal(1.0, 0.0, 0.29) > 0) == 29


def test_duty_extremes() -> None:
    np.testing.assert_array_equal(signal(0.5, 0.0, 0.0), -0.5)
    np.testing.assert_array_equal(signal(0.5, 0.0, 1.0), 0.5)


def test_phase_rotates_left_by_whole_samples() -> None:
    base = signal(1.0, 0.0, 0.5)
    np.testing.assert_array_equal(signal(1.0, 0.25, 0.5), np.roll(base, -25))
    np.testing.assert_array_equal(signal(1.0, 1.0, 0.5), base)


def test_smoothing_is_a_normalised_circular_gaussian_convolution() -> None:
    square = signal(1.0, 0.0, 0.4)
    smooth = control_signals(
        np.array(1.0), np.array(0.0), np.array(0.4), samples=100, half_width=10, sigma=3.0
    )
    offsets = np.arange(-10, 11)
    kernel = np.exp(-(offsets**2) / 18.0)
    kernel /= kernel.sum()
    expected = np.array(
        [
            sum(k * square[(i + o) % 100] for o, k in zip(offsets, kernel, strict=True))
            for i in range(100)
        ]
    )
    np.testing.assert_allclose(smooth, expected, atol=1e-12)
    # Smoothing keeps the mean, bounds and plateaus, and softens the edges.
    assert smooth.mean() == pytest.approx(square.mean())
    assert np.abs(smooth).max() <= 1.0 + 1e-12
    assert smooth[20] == pytest.approx(1.0)  # middle of the up plateau
    assert np.abs(np.diff(smooth)).max() < 0.5 * np.abs(np.diff(square)).max()


def test_signals_are_batched_over_any_leading_shape() -> None:
    rng = np.random.default_rng(0)
    a, p, d = rng.random((3, 5, 4))
    batch = control_signals(a, p, d, samples=100, half_width=10, sigma=3.0)
    assert batch.shape == (5, 4, 100)
    one = control_signals(a[2, 1], p[2, 1], d[2, 1], samples=100, half_width=10, sigma=3.0)
    np.testing.assert_allclose(batch[2, 1], one)


def test_joint_table_layout_and_coupling() -> None:
    rng = np.random.default_rng(1)
    genotype = rng.random(GENOTYPE_DIM)
    table = joint_target_table(genotype, CONFIG)[0]
    assert table.shape == (CONFIG.samples_per_period, len(JOINT_NAMES))
    for leg in range(4):
        shoulder, elbow, wrist = table[:, 3 * leg], table[:, 3 * leg + 1], table[:, 3 * leg + 2]
        g = genotype[6 * leg : 6 * leg + 6]
        kw = {"samples": 100, "half_width": 10, "sigma": 3.0}
        np.testing.assert_allclose(
            shoulder, CONFIG.shoulder_amplitude_rad * control_signals(*g[:3], **kw)
        )
        np.testing.assert_allclose(elbow, CONFIG.leg_amplitude_rad * control_signals(*g[3:], **kw))
        np.testing.assert_allclose(wrist, -elbow)


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, GENOTYPE_DIM, elements=st.floats(0.0, 1.0)))
def test_targets_stay_within_the_configured_ranges(genotype: np.ndarray) -> None:
    table = joint_target_table(genotype, CONFIG)[0]
    limits = np.array(
        [CONFIG.shoulder_amplitude_rad, CONFIG.leg_amplitude_rad, CONFIG.leg_amplitude_rad] * 4
    )
    assert np.all(np.abs(table) <= limits + 1e-12)


def test_full_amplitude_reaches_the_range() -> None:
    genotype = np.tile([1.0, 0.0, 0.5], 8)
    table = joint_target_table(genotype, CONFIG)[0]
    assert np.abs(table[:, 0]).max() == pytest.approx(CONFIG.shoulder_amplitude_rad)
    assert np.abs(table[:, 1]).max() == pytest.approx(CONFIG.leg_amplitude_rad)


def test_targets_at_is_periodic_and_held_between_samples() -> None:
    controller = PeriodicGaitController(np.random.default_rng(2).random(GENOTYPE_DIM), CONFIG)
    for t in (0.0, 0.013, 0.5, 0.999):
        np.testing.assert_array_equal(controller.targets_at(t), controller.targets_at(t + 1.0))
        np.testing.assert_array_equal(controller.targets_at(t), controller.targets_at(t + 3.0))
    np.testing.assert_array_equal(controller.targets_at(0.020), controller.targets_at(0.0299))
    np.testing.assert_array_equal(controller.targets_at(0.02), controller.table[2])


def test_period_is_configurable() -> None:
    config = ControllerConfig(period_s=2.0)
    controller = PeriodicGaitController(np.full(GENOTYPE_DIM, 0.3), config)
    np.testing.assert_array_equal(controller.targets_at(0.5), controller.table[25])


@pytest.mark.parametrize(
    ("genotype", "message"),
    [
        (np.zeros(23), r"shape \(23,\): must be \(24,\)"),
        (np.zeros((2, 3, 24)), r"must be \(24,\) or \(n, 24\)"),
        (np.full(24, np.nan), "NaN or infinite"),
        (np.r_[np.zeros(23), math.inf], "NaN or infinite"),
        (np.r_[np.zeros(23), 1.5], r"value 1.5 outside \[0, 1\]"),
        (np.r_[-0.1, np.zeros(23)], r"value -0.1 outside \[0, 1\]"),
    ],
)
def test_bad_genotypes_are_refused(genotype: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PeriodicGaitController(genotype, CONFIG)


def test_bad_time_is_refused() -> None:
    controller = PeriodicGaitController(np.zeros(GENOTYPE_DIM), CONFIG)
    with pytest.raises(ValueError, match="t_s"):
        controller.targets_at(-1.0)
    with pytest.raises(ValueError, match="t_s"):
        controller.targets_at(math.nan)


def test_controller_does_not_alias_the_callers_genotype() -> None:
    genotype = np.full(GENOTYPE_DIM, 0.5)
    controller = PeriodicGaitController(genotype, CONFIG)
    genotype[:] = 0.0
    assert controller.genotype[0] == 0.5
    with pytest.raises(ValueError, match="read-only"):
        controller.genotype[0] = 1.0


def test_a_crouch_raises_the_feet_with_the_lower_legs_vertical() -> None:
    targets = crouch_targets(-0.5)
    assert targets.shape == (12,)
    per_leg = targets.reshape(4, 3)
    assert np.all(per_leg[:, 0] == 0.0)  # shoulders neutral
    assert np.all(per_leg[:, 1] == -0.5)
    assert np.all(per_leg[:, 2] == 0.5)
    with pytest.raises(ValueError, match="elbow_rad = nan: must be finite"):
        crouch_targets(math.nan)


def test_a_controller_started_from_joint_angles_ramps_into_its_gait() -> None:
    assert CONFIG.ramp_s == 0.0  # off by default: the gait's own targets from 0 s
    ramp_s = 0.3
    config = ControllerConfig(ramp_s=ramp_s)
    gait = PeriodicGaitController(np.random.default_rng(1).random(GENOTYPE_DIM), config)
    start = np.linspace(-0.3, 0.3, 12)
    ramped = gait.starting_from(start)
    np.testing.assert_allclose(ramped.targets_at(0.0), start)  # no jump: where the joints are
    half = ramped.targets_at(0.5 * ramp_s)
    np.testing.assert_allclose(half, 0.5 * (start + gait.targets_at(0.5 * ramp_s)))
    for t in (ramp_s, 1.0, 4.99):  # from ramp_s on, the gait's own
        np.testing.assert_array_equal(ramped.targets_at(t), gait.targets_at(t))
    np.testing.assert_array_equal(ramped.genotype, gait.genotype)
    # Without a start (as the model sees it) or with no ramp, the gait's own from 0 s.
    assert gait.start_rad is None
    jumping = PeriodicGaitController(gait.genotype, CONFIG)
    np.testing.assert_array_equal(jumping.starting_from(start).targets_at(0.0),
                                  gait.targets_at(0.0))  # fmt: skip
    with pytest.raises(ValueError, match=r"start_rad: shape \(3,\), need \(12,\)"):
        gait.starting_from(np.zeros(3))
    with pytest.raises(ValueError, match="need"):
        gait.starting_from(np.full(12, np.nan))


def test_a_negative_ramp_is_refused_in_one_line_and_a_long_one_ramps_throughout() -> None:
    from rfqd_rt.config import ConfigError, parse_config

    with pytest.raises(ConfigError, match=r"controller.ramp_s = -0.1: must be >= 0"):
        parse_config("[controller]\nramp_s = -0.1\n")
    # A ramp longer than an execution (short test executions): still blending at its end.
    config = parse_config("[controller]\nexecution_s = 0.3\nramp_s = 0.6\n").controller
    gait = PeriodicGaitController(np.random.default_rng(1).random(GENOTYPE_DIM), config)
    start = np.zeros(12)
    np.testing.assert_allclose(
        gait.starting_from(start).targets_at(0.29), 0.29 / 0.6 * gait.targets_at(0.29)
    )
