"""rfqd_rt.calibration: the model's disagreement scaled by how far its executed picks missed."""

from __future__ import annotations

import numpy as np
import pytest

from rfqd_rt.calibration import DisagreementCalibration, is_model_pick


def test_the_scale_is_one_until_enough_picks_then_the_median_ratio() -> None:
    calibration = DisagreementCalibration(window=5, min_picks=3)
    calibration.observe(0.3, 0.1)  # ratio 3
    calibration.observe(0.1, 0.1)  # ratio 1
    assert calibration.scale == 1.0
    assert calibration.picks == 2
    calibration.observe(0.2, 0.05)  # ratio 4
    assert calibration.scale == pytest.approx(3.0)  # median of 3, 1, 4


def test_the_window_keeps_the_latest_picks_only() -> None:
    calibration = DisagreementCalibration(window=3, min_picks=1)
    for _ in range(3):
        calibration.observe(0.5, 0.1)  # ratio 5
    for _ in range(2):
        calibration.observe(0.1, 0.1)  # ratio 1: two of the three kept now
    assert calibration.picks == 3
    assert calibration.scale == pytest.approx(1.0)


def test_window_zero_turns_it_off() -> None:
    calibration = DisagreementCalibration(window=0, min_picks=1)
    calibration.observe(0.5, 0.1)
    assert not calibration.enabled
    assert (calibration.scale, calibration.picks) == (1.0, 0)
    assert calibration.state().shape == (0,)


def test_a_pick_without_disagreement_does_not_blow_up_the_scale() -> None:
    calibration = DisagreementCalibration(window=1, min_picks=1)
    calibration.observe(0.2, 0.0)
    assert np.isfinite(calibration.scale)
    assert calibration.scale <= 50.0


@pytest.mark.parametrize(
    ("error", "disagreement", "match"),
    [(-0.1, 0.1, "error_m"), (float("nan"), 0.1, "error_m"), (0.1, float("inf"), "disagreement_m")],
)
def test_bad_picks_are_refused_by_name(error: float, disagreement: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DisagreementCalibration(window=3, min_picks=1).observe(error, disagreement)


def test_bad_settings_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="window = -1"):
        DisagreementCalibration(window=-1, min_picks=1)
    with pytest.raises(ValueError, match="min_picks = 0"):
        DisagreementCalibration(window=3, min_picks=0)


def test_state_and_load_continue_the_same_scale() -> None:
    first = DisagreementCalibration(window=4, min_picks=2)
    for error in (0.1, 0.3, 0.25, 0.4, 0.2):
        first.observe(error, 0.1)
    second = DisagreementCalibration(window=4, min_picks=2)
    second.load(first.state())
    assert second.scale == first.scale
    assert second.picks == first.picks
    first.observe(0.9, 0.1)
    second.observe(0.9, 0.1)
    assert second.scale == first.scale
    with pytest.raises(ValueError, match="calibration ratio -1"):
        second.load([-1.0])


def test_picks_that_miss_three_fold_are_expected_right_on_the_next_ones() -> None:
    # The runs' situation: errors about 3 x the disagreement, noisily; the scale fitted on
    # earlier picks states the later ones' errors (median ratio ~1), the raw one does not.
    rng = np.random.default_rng(0)
    disagreement = rng.uniform(0.02, 0.06, 600)
    error = 3.0 * disagreement * rng.lognormal(0.0, 0.5, 600)
    calibration = DisagreementCalibration(window=30, min_picks=10)
    calibrated = []
    for e, d in zip(error, disagreement, strict=True):
        calibrated.append(e / (calibration.scale * d))
        calibration.observe(e, d)
    later = np.array(calibrated[100:])
    assert np.median(error[100:] / disagreement[100:]) == pytest.approx(3.0, rel=0.1)
    assert 0.8 < np.median(later) < 1.25


def test_model_picks_are_the_bsp_and_imagined_homing() -> None:
    assert is_model_pick("bsp")
    assert is_model_pick("bsp: stale candidates")
    assert is_model_pick("recovery: imagined")
    for reason in ("recovery", "variation", "random start", "no safe candidate: least unsafe"):
        assert not is_model_pick(reason)
