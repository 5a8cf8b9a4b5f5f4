"""rfqd-rt calibrate: the learner's cost model measured here, printed as a [learner] section."""

from __future__ import annotations

import dataclasses

import pytest

from rfqd_rt.config import parse_config
from scheduler.cli import main
from scheduler.learner.cost_timing import calibrate, fit_slice_cost

TINY = ["model.hidden_units=16", "model.members=2", "imagination.batch_size=16"]


def test_the_printed_section_is_a_config_that_charges_what_was_measured() -> None:
    config = parse_config("", TINY)
    result = calibrate(config, repeats=1, transitions=64, out=None)
    # The constants are the fit of what was timed: a retraining over every sample it saw
    # (64 transitions and their mirror images, 3 epochs), and the two slices of imagination.
    assert result.trained_samples == 64 * 2 * 3
    assert result.train_s_per_sample_epoch * result.trained_samples == pytest.approx(result.train_s)
    assert (result.rollout_s_per_call, result.rollout_s_per_candidate) == fit_slice_cost(
        *result.slices
    )
    assert [batch for batch, _ in result.slices] == [64, 256]
    assert all(seconds > 0 for _, seconds in result.slices)
    assert result.threads == 1  # model.threads = 0: one, as the learner node runs
    # Pasted into a config, it is that config's cost model (no key misspelt, none out of range).
    pasted = parse_config(result.toml(config), TINY)
    learner = pasted.learner
    assert learner.train_s_per_sample_epoch == pytest.approx(
        result.train_s_per_sample_epoch, rel=1e-2
    )
    assert learner.rollout_s_per_call == pytest.approx(
        result.rollout_s_per_call, rel=1e-2, abs=1e-9
    )
    assert learner.rollout_s_per_candidate == pytest.approx(
        result.rollout_s_per_candidate, rel=1e-2
    )
    assert dataclasses.replace(pasted, learner=config.learner) == config  # nothing else changed


def test_the_slice_cost_is_the_line_through_the_two_timings() -> None:
    per_call, per_candidate = fit_slice_cost((64, 0.010), (256, 0.034))
    assert per_candidate == pytest.approx(0.024 / 192)
    assert per_call == pytest.approx(0.010 - 64 * 0.024 / 192)
    # Noise made the larger batch faster: the slope is floored, the intercept what is left.
    assert fit_slice_cost((64, 0.010), (256, 0.009)) == pytest.approx((0.010 - 64e-9, 1e-9))
    # A steep line through the origin's far side: the intercept is floored at zero.
    assert fit_slice_cost((64, 0.001), (256, 0.101))[0] == 0.0
    with pytest.raises(ValueError, match="must be larger"):
        fit_slice_cost((256, 0.01), (64, 0.02))


def test_the_command_prints_toml_on_stdout_and_progress_on_stderr(capsys) -> None:
    flags = [f for key in TINY for f in ("--set", key)]
    assert main(["calibrate", "--repeats", "1", *flags]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("[learner]  # rfqd-rt calibrate on ")
    assert "timing slices of imagination" in captured.err
    parse_config(captured.out)  # stdout alone is a valid config


def test_zero_repeats_is_a_one_line_error(capsys) -> None:
    assert main(["calibrate", "--repeats", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rfqd-rt: error: --repeats 0: must be at least 1"]
