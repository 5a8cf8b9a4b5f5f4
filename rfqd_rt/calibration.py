"""How far off the model's picks land, in units of its disagreement: an online recalibration.

The ensemble's disagreement (the spread of its members' end points) under-states the error
of the controllers the BSP picks by a stable factor: ~3 in every block of 100 executions
of the 2-hour runs (2.0-4.1 from the first model to the 1,600th execution, 4 seeds;
``bench/diagnostics/model_accuracy.py --run``), with or without mirror images. The members,
trained on the same data from a warm start, agree with each other more than with the robot.

:class:`DisagreementCalibration` fits that factor where it matters, on the executed picks:
the scale is the median of ``error / disagreement`` over the last ``window`` picks (the
standard scalar recalibration of a regressor's uncertainty, fitted on data it was not
trained on: a pick's outcome is known only after its model chose it). The model's
*expected error* of the next pick is ``scale * disagreement``. The median is the target's
own statistic (the median of ``error / (scale * disagreement)`` over the next picks is 1 if
the ratio's distribution holds), and it is robust to the picks that tip or hit a model
blind spot. Until ``min_picks`` picks are known the scale is 1 (the raw disagreement).

It changes what the model *states* about its picks (``disagreement_scale`` on every
``/episode``), not what the BSP picks: the ranking's ``imagination.disagreement_penalty``
stays a weight on the raw spread (a penalty three times as large, about the scale, was
measured better in two seeds of four and worse in two: see the README).

Measured on the 4 seeds' 2-hour recordings (replayed, window 30): error / expected error
0.99-1.00 over the picks from the 100th execution on, 0.78-1.21 per block of 100 (raw:
2.69-3.06). A scale cannot make the disagreement tell the picks that will miss from the
others: the rank correlation of disagreement and error is 0.24-0.28, and a constant expected
error (the median of the last 30 errors) is as close to each pick's error.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np

__all__ = ["DisagreementCalibration", "is_model_pick"]

# Ratios are kept within these bounds: a pick whose disagreement is ~0 would otherwise
# give a ratio that says nothing about the next one.
_MIN_DISAGREEMENT_M = 1e-4
_SCALE_BOUNDS = (0.05, 50.0)


def is_model_pick(reason: str) -> bool:
    """True for the executions whose controller the model chose and whose outcome it
    predicted: the BSP's picks (``bsp...``) and imagined homing (``recovery: imagined``)."""
    return reason.startswith("bsp") or reason == "recovery: imagined"


class DisagreementCalibration:
    """The factor by which the model's picks miss, in units of its disagreement (module
    docstring). ``window`` = 0 turns it off (the scale stays 1)."""

    def __init__(self, *, window: int, min_picks: int) -> None:
        if window < 0:
            raise ValueError(f"window = {window}: must be >= 0 (0: off)")
        if min_picks < 1:
            raise ValueError(f"min_picks = {min_picks}: must be >= 1")
        self.window = window
        self.min_picks = min_picks
        self._ratios: deque[float] = deque(maxlen=max(window, 1))

    @property
    def enabled(self) -> bool:
        return self.window > 0

    @property
    def picks(self) -> int:
        """Picks the scale is fitted on now (at most ``window``)."""
        return len(self._ratios) if self.enabled else 0

    @property
    def scale(self) -> float:
        """The current factor: the model expects its next pick to miss by about
        ``scale * disagreement``."""
        if not self.enabled or len(self._ratios) < self.min_picks:
            return 1.0
        return float(np.clip(np.median(self._ratios), *_SCALE_BOUNDS))

    def observe(self, error_m: float, disagreement_m: float) -> None:
        """One executed pick: how far it landed from its prediction, and the disagreement
        the model had about it (both m, >= 0).

        Raises:
            ValueError: a negative or non-finite value.
        """
        if not (np.isfinite(error_m) and error_m >= 0):
            raise ValueError(f"error_m = {error_m}: must be finite and >= 0")
        if not (np.isfinite(disagreement_m) and disagreement_m >= 0):
            raise ValueError(f"disagreement_m = {disagreement_m}: must be finite and >= 0")
        if not self.enabled:
            return
        self._ratios.append(error_m / max(disagreement_m, _MIN_DISAGREEMENT_M))

    def state(self) -> np.ndarray:
        """The ratios the scale is fitted on, oldest first: (picks,)."""
        return np.array(self._ratios, dtype=np.float64)

    def load(self, ratios: Iterable[float]) -> None:
        """Continue from :meth:`state` (a checkpoint's)."""
        self._ratios.clear()
        for ratio in np.asarray(list(ratios), dtype=np.float64).reshape(-1):
            if not (np.isfinite(ratio) and ratio >= 0):
                raise ValueError(f"calibration ratio {ratio}: must be finite and >= 0")
            if self.enabled:
                self._ratios.append(float(ratio))
