"""Independent, reproducible random streams derived from the run's one seed.

Each consumer (the simulated mocap, the QD loop, the model...) asks for its own named
stream, so adding a consumer or drawing more numbers in one never shifts another's numbers.
"""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["rng_for"]


def rng_for(seed: int, stream: str) -> np.random.Generator:
    """A numpy Generator for ``stream`` (a stable name such as ``"mocap"``) under ``seed``."""
    if seed < 0:
        raise ValueError(f"seed = {seed}: must be >= 0")
    return np.random.default_rng(
        np.random.SeedSequence(seed, spawn_key=(zlib.crc32(stream.encode()),))
    )
