"""Iso+LineDD variation (Vassiliades & Mouret, GECCO 2018).

Each offspring is ``x = a + sigma_iso * N(0, I) + sigma_line * N(0, 1) * (b - a)``, clipped
to ``[low, high]``: an isotropic Gaussian step plus a step along the line to a second
elite (one scalar per offspring), which exploits the correlations between elites.
The caller draws the parents (uniformly from the archive in MAP-Elites).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["iso_line_dd"]


def iso_line_dd(
    parents_a: np.ndarray,
    parents_b: np.ndarray,
    rng: np.random.Generator,
    *,
    sigma_iso: float = 0.01,
    sigma_line: float = 0.2,
    low: float = 0.0,
    high: float = 1.0,
) -> np.ndarray:
    """Offspring (n, dim) of parent pairs ``parents_a``, ``parents_b`` of shape (n, dim)."""
    a = np.asarray(parents_a, dtype=np.float64)
    b = np.asarray(parents_b, dtype=np.float64)
    if a.ndim != 2 or a.shape != b.shape:
        raise ValueError(f"parents: shapes {a.shape} and {b.shape}, must both be (n, dim)")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("parents: contain NaN or infinite values")
    for name, sigma in (("sigma_iso", sigma_iso), ("sigma_line", sigma_line)):
        if not (math.isfinite(sigma) and sigma >= 0.0):
            raise ValueError(f"{name} = {sigma!r}: must be finite and >= 0")
    if not low < high:
        raise ValueError(f"low, high = {low!r}, {high!r}: need low < high")
    iso = rng.normal(0.0, 1.0, a.shape) * sigma_iso
    line = rng.normal(0.0, 1.0, (a.shape[0], 1)) * sigma_line
    return np.clip(a + iso + line * (b - a), low, high)
