"""replay.prediction_accuracy: the model's error on the controllers it chose, by block."""

from __future__ import annotations

import pytest

from replay.prediction_accuracy import model_picks, prediction_blocks, replayed_scales


def _episode(index: int, reason: str, measured, predicted, disagreement, outcome="completed"):  # type: ignore[no-untyped-def]
    return {
        "index": index, "reason": reason, "outcome": outcome, "descriptor_m": measured,
        "predicted_descriptor_m": predicted, "disagreement_m": disagreement,
    }  # fmt: skip


def test_only_the_models_completed_picks_count() -> None:
    episodes = [
        _episode(0, "bsp", (0.3, 0.0), (0.1, 0.0), 0.05),
        _episode(1, "bsp: stale candidates", (0.0, 0.1), (0.0, 0.0), 0.1),
        _episode(2, "recovery: imagined", (0.0, 0.0), (0.0, 0.05), 0.05),
        _episode(3, "recovery", (0.0, 0.0), (0.0, 0.3), None),  # an archive elite's
        _episode(4, "variation", (0.2, 0.0), None, None),
        _episode(5, "bsp", (0.2, 0.0), (0.0, 0.0), 0.05, outcome="preempted"),
    ]
    assert [e["index"] for e in model_picks(episodes)] == [0, 1, 2]


def test_blocks_give_median_error_disagreement_and_their_ratio() -> None:
    episodes = [_episode(i, "bsp", (0.1 * (i + 1), 0.0), (0.0, 0.0), 0.1) for i in range(4)]
    episodes.append(_episode(7, "bsp", (0.0, 0.06), (0.0, 0.0), 0.02))
    first, second = prediction_blocks(reversed(episodes), block=5)
    assert (first.first, first.last, first.picks) == (0, 4, 4)
    assert first.median_error_m == pytest.approx(0.25)  # errors 0.1, 0.2, 0.3, 0.4
    assert first.median_disagreement_m == pytest.approx(0.1)
    assert first.median_ratio == pytest.approx(2.5)
    assert (second.first, second.picks, second.median_ratio) == (5, 1, pytest.approx(3.0))
    with pytest.raises(ValueError, match="block = 0"):
        prediction_blocks(episodes, block=0)


def test_blocks_give_the_ratio_to_the_predictive_spread_where_picks_carry_it() -> None:
    with_std = [
        {**_episode(i, "bsp", (0.1 * (i + 1), 0.0), (0.0, 0.0), 0.05), "predicted_std_m": 0.1}
        for i in range(3)
    ]
    older = _episode(3, "bsp", (0.4, 0.0), (0.0, 0.0), 0.1)  # recorded before the field
    (block,) = prediction_blocks([*with_std, older], block=10)
    assert block.picks == 4
    assert block.median_predicted_std_m == pytest.approx(0.1)
    assert block.median_predictive_ratio == pytest.approx(2.0)  # 0.1, 0.2, 0.3 over 0.1
    (none,) = prediction_blocks([older], block=10)
    assert none.median_predictive_ratio != none.median_predictive_ratio  # NaN: nothing to say


def test_blocks_give_the_ratio_to_the_expected_error_recorded_or_replayed() -> None:
    recorded = [
        {**_episode(i, "bsp", (0.3, 0.0), (0.0, 0.0), 0.05), "disagreement_scale": 4.0}
        for i in range(3)
    ]
    (block,) = prediction_blocks(recorded, block=10)
    assert block.median_ratio == pytest.approx(6.0)  # 0.3 / 0.05
    assert block.median_expected_error_m == pytest.approx(0.2)  # 0.05 x 4
    assert block.median_calibrated_ratio == pytest.approx(1.5)
    older = [_episode(i, "bsp", (0.3, 0.0), (0.0, 0.0), 0.1) for i in range(4)]
    scales = replayed_scales(older, window=2, min_picks=2)
    # Each pick's factor is fitted on the picks before it: 1 until two are known, then 3.
    assert scales == {0: 1.0, 1: 1.0, 2: pytest.approx(3.0), 3: pytest.approx(3.0)}
    (replayed,) = prediction_blocks(older, block=10, scales=scales)
    assert replayed.median_calibrated_ratio == pytest.approx(2.0)  # 3, 3, 1, 1
    (without,) = prediction_blocks(older, block=10)
    assert without.median_calibrated_ratio != without.median_calibrated_ratio  # NaN
    with pytest.raises(ValueError, match="window = 0"):
        replayed_scales(older, window=0, min_picks=1)
