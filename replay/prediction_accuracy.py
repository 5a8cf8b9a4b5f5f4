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
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from replay.recorder import read_recording
from replay.run_directory import RunDirectory

__all__ = ["PredictionBlock", "model_picks", "prediction_blocks", "recorded_episodes"]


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


def model_picks(episodes: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The completed executions whose controller the model chose, with its prediction."""
    return [
        e for e in episodes
        if e.get("outcome") == "completed"
        and e.get("predicted_descriptor_m") is not None
        and e.get("disagreement_m") is not None
        and (str(e.get("reason", "")).startswith("bsp") or e.get("reason") == "recovery: imagined")
    ]  # fmt: skip


def prediction_blocks(
    episodes: Iterable[Mapping[str, Any]], *, block: int = 30
) -> list[PredictionBlock]:
    """Blocks of ``block`` consecutive executions (by ``index``) with at least one pick.

    Args:
        episodes: ``/episode`` messages as mappings (any order).
        block: executions per block.

    Raises:
        ValueError: ``block`` < 1.
    """
    if block < 1:
        raise ValueError(f"block = {block}: must be at least 1")
    by_block: dict[int, list[tuple[float, float, float]]] = {}
    for e in model_picks(episodes):
        error = float(np.linalg.norm(np.subtract(e["descriptor_m"], e["predicted_descriptor_m"])))
        std = e.get("predicted_std_m")
        by_block.setdefault(int(e["index"]) // block, []).append(
            (error, float(e["disagreement_m"]), float("nan") if std is None else float(std))
        )
    blocks = []
    for k in sorted(by_block):
        errors, spreads, stds = (np.array(v) for v in zip(*by_block[k], strict=True))
        ratios = errors / np.maximum(spreads, 1e-9)
        has_std = np.isfinite(stds)
        predictive = errors[has_std] / np.maximum(stds[has_std], 1e-9)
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
