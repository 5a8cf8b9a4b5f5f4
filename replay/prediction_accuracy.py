"""Does the model's prediction hold for what is executed? Read off a run's recording.

Every execution the model chose (the BSP's picks, ``reason`` starting with ``bsp``, and
imagined homing, ``recovery: imagined``) carries on its ``/episode`` the descriptor the
model predicted and the ensemble's disagreement; the recording also holds what the robot
really did. :func:`prediction_blocks` groups those executions in blocks of consecutive
executions and gives, per block, the median error of the prediction, the median
disagreement and the median of their ratio: a calibrated model has errors about as large as
its disagreement (ratio near 1); an over-confident one, a ratio well above 1. The BSP's picks
also carry the *predictive* spread (``predicted_std_m``: the disagreement and the noise the
model predicts, :mod:`rfqd_rt.model`), and the blocks give the error's ratio to it too.

Since ``imagination.calibration_window`` every pick also carries the online calibration's
factor (``disagreement_scale``, :mod:`rfqd_rt.calibration`): the model's *expected error* is
the disagreement times it, fitted on the picks before, and the blocks give the error's ratio
to that too. For a recording from before it, :func:`replayed_scales` gives the factor the
calibration would have had at each pick, from the same picks in the same order (the same
code as the run's: what the calibration would have stated about those picks).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from replay.mcap_file import read_recording
from replay.run_directory import RunDirectory
from rfqd_rt.calibration import DisagreementCalibration, is_model_pick

__all__ = [
    "PredictionBlock",
    "calibration_scales",
    "model_picks",
    "picks_from",
    "prediction_blocks",
    "recorded_episodes",
    "replayed_scales",
]


@dataclass(frozen=True, slots=True)
class PredictionBlock:
    """The model's picks among executions ``first`` to ``last`` (0-based, inclusive)."""

    first: int
    last: int
    picks: int
    median_error_m: float
    median_disagreement_m: float
    median_ratio: float  # of error to disagreement, pick by pick
    # Of the picks that carry the predictive spread (recordings before it have none): NaN if none.
    median_predicted_std_m: float = float("nan")
    median_predictive_ratio: float = float("nan")  # of error to predictive spread
    # Of the picks with a calibration factor (recorded or replayed): NaN if none.
    median_expected_error_m: float = float("nan")  # disagreement x the calibration's factor
    median_calibrated_ratio: float = float("nan")  # of error to expected error


def model_picks(episodes: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The completed executions whose controller the model chose, with its prediction."""
    return [
        e for e in episodes
        if e.get("outcome") == "completed"
        and e.get("predicted_descriptor_m") is not None
        and e.get("disagreement_m") is not None
        and is_model_pick(str(e.get("reason", "")))
    ]  # fmt: skip


def _error_m(episode: Mapping[str, Any]) -> float:
    return float(
        np.linalg.norm(np.subtract(episode["descriptor_m"], episode["predicted_descriptor_m"]))
    )


def replayed_scales(
    episodes: Iterable[Mapping[str, Any]], *, window: int, min_picks: int
) -> dict[int, float]:
    """The calibration's factor at each model pick (by ``index``), fitted on the picks
    before it as a run with ``imagination.calibration_window = window`` fits it.

    Raises:
        ValueError: ``window`` < 1 or ``min_picks`` < 1.
    """
    if window < 1:
        raise ValueError(f"window = {window}: must be at least 1")
    calibration = DisagreementCalibration(window=window, min_picks=min_picks)
    scales = {}
    for e in sorted(model_picks(episodes), key=lambda e: int(e["index"])):
        scales[int(e["index"])] = calibration.scale
        calibration.observe(_error_m(e), float(e["disagreement_m"]))
    return scales


def calibration_scales(
    episodes: list[Mapping[str, Any]], *, window: int, min_picks: int
) -> dict[int, float] | None:
    """None when the picks carry their recorded factor, else :func:`replayed_scales`."""
    if any(e.get("disagreement_scale") is not None for e in model_picks(episodes)):
        return None
    return replayed_scales(episodes, window=window, min_picks=min_picks)


def picks_from(
    episodes: list[Mapping[str, Any]], first: int, *, window: int, min_picks: int
) -> PredictionBlock | None:
    """All model picks from the ``first``-th execution on (1-based) as one block, the
    expected error recorded or replayed (:func:`calibration_scales`); None without picks."""
    scales = calibration_scales(episodes, window=window, min_picks=min_picks)
    late = [e for e in episodes if int(e["index"]) >= first - 1]
    blocks = prediction_blocks(late, block=10**12, scales=scales)
    return blocks[0] if blocks else None


def prediction_blocks(
    episodes: Iterable[Mapping[str, Any]],
    *,
    block: int = 30,
    scales: Mapping[int, float] | None = None,
) -> list[PredictionBlock]:
    """Blocks of ``block`` consecutive executions (by ``index``) with at least one pick.

    Args:
        episodes: ``/episode`` messages as mappings (any order).
        block: executions per block.
        scales: the calibration's factor per pick ``index`` (:func:`replayed_scales`), for
            the picks that do not carry a recorded ``disagreement_scale``.

    Raises:
        ValueError: ``block`` < 1.
    """
    if block < 1:
        raise ValueError(f"block = {block}: must be at least 1")
    by_block: dict[int, list[tuple[float, float, float, float]]] = {}
    for e in model_picks(episodes):
        std = e.get("predicted_std_m")
        scale = e.get("disagreement_scale")
        if scale is None and scales is not None:
            scale = scales.get(int(e["index"]))
        by_block.setdefault(int(e["index"]) // block, []).append(
            (
                _error_m(e), float(e["disagreement_m"]),
                float("nan") if std is None else float(std),
                float("nan") if scale is None else float(scale),
            )
        )  # fmt: skip
    blocks = []
    for k in sorted(by_block):
        errors, spreads, stds, factors = (np.array(v) for v in zip(*by_block[k], strict=True))
        ratios = errors / np.maximum(spreads, 1e-9)
        has_std = np.isfinite(stds)
        predictive = errors[has_std] / np.maximum(stds[has_std], 1e-9)
        has_scale = np.isfinite(factors)
        expected = spreads[has_scale] * factors[has_scale]
        calibrated = errors[has_scale] / np.maximum(expected, 1e-9)
        blocks.append(
            PredictionBlock(
                first=k * block, last=(k + 1) * block - 1, picks=len(errors),
                median_error_m=float(np.median(errors)),
                median_disagreement_m=float(np.median(spreads)),
                median_ratio=float(np.median(ratios)),
                median_predicted_std_m=(
                    float(np.median(stds[has_std])) if has_std.any() else float("nan")
                ),
                median_predictive_ratio=(
                    float(np.median(predictive)) if has_std.any() else float("nan")
                ),
                median_expected_error_m=(
                    float(np.median(expected)) if has_scale.any() else float("nan")
                ),
                median_calibrated_ratio=(
                    float(np.median(calibrated)) if has_scale.any() else float("nan")
                ),
            )
        )  # fmt: skip
    return blocks


def recorded_episodes(run: Path) -> list[dict[str, Any]]:
    """Every ``/episode`` of a run folder's recordings (all segments), in order."""
    directory = RunDirectory.existing(run)
    episodes: dict[int, dict[str, Any]] = {}
    for segment in directory.segments():
        recording = read_recording(
            segment, keep=lambda key: key.endswith("/episode"), attachments=False
        )
        for message in recording.messages:
            episode = json.loads(message.data)
            episodes[int(episode["index"])] = episode
    return [episodes[i] for i in sorted(episodes)]
