"""Quality-diversity loops as ask/tell objects: the caller executes, the loop decides.

``ask()`` returns the next genotype to execute on the robot; ``tell(...)`` reports what that
execution measured. Nothing here knows about time, robots or I/O.
"""

from __future__ import annotations

import numpy as np

from rfqd_rt.controller import GENOTYPE_DIM, validate_genotypes

__all__ = ["RandomControllers"]


class RandomControllers:
    """The baseline of no learning: every genotype uniform in [0, 1]^24."""

    name = "random"

    def __init__(self, *, rng: np.random.Generator) -> None:
        self._rng = rng
        self.evaluations = 0

    def ask(self) -> np.ndarray:
        return self._rng.random(GENOTYPE_DIM)

    def tell(self, genotype: np.ndarray, fitness: float, descriptor: np.ndarray) -> None:
        validate_genotypes(genotype)
        self.evaluations += 1
