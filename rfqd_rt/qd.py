"""Quality-diversity loops as ask/tell objects: the caller executes, the loop decides.

``ask()`` returns the next genotype to execute on the robot; ``tell(...)`` reports what that
execution measured and returns how the archive judged it. Nothing here knows about time,
robots or I/O. Both loops keep an :class:`~rfqd_rt.archive.UnstructuredArchive` with the
same rules, so their archives compare directly.

- :class:`MapElites`: ``initial_random`` uniform genotypes, then Iso+LineDD offspring of
  two elites drawn uniformly from the archive (reset-free MAP-Elites, the paper's baseline).
- :class:`RandomControllers`: uniform genotypes only (no learning at all).

A loop's whole state (archive, generator state, counters) is :meth:`state` (numpy arrays
and plain values, never pickled) and :meth:`from_state` resumes it exactly.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np

from rfqd_rt.archive import AddResult, ArchiveMetrics, UnstructuredArchive
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import GENOTYPE_DIM, validate_genotypes
from rfqd_rt.variation import iso_line_dd

__all__ = ["IMAGINED_EXTRAS", "REAL_EXTRAS", "MapElites", "RandomControllers", "make_archive"]

# What each archive entry carries besides genotype, fitness and descriptor.
REAL_EXTRAS = ("heading_change_rad",)  # measured turn of the execution: recovery plans with it
IMAGINED_EXTRAS = ("heading_change_rad", "disagreement_m")


def make_archive(
    config: ExperimentConfig, extras: tuple[str, ...] = REAL_EXTRAS
) -> UnstructuredArchive:
    """An archive of the configured experiment (2-D descriptors, 24-D genotypes)."""
    a = config.archive
    return UnstructuredArchive(
        l=a.l_m, k=a.k, eps=a.eps, descriptor_dim=2, genotype_dim=GENOTYPE_DIM,
        grid_low=-a.coverage_range_m, grid_high=a.coverage_range_m, grid_cells=a.coverage_cells,
        extra_dim=len(extras),
    )  # fmt: skip


class MapElites:
    """Reset-free MAP-Elites on an unstructured archive."""

    name = "map-elites"

    def __init__(
        self,
        *,
        archive: UnstructuredArchive,
        rng: np.random.Generator,
        initial_random: int = 10,
        sigma_iso: float = 0.01,
        sigma_line: float = 0.2,
    ) -> None:
        if initial_random < 1:
            raise ValueError(f"initial_random = {initial_random!r}: must be >= 1")
        self.archive = archive
        self._rng = rng
        self.initial_random = initial_random
        self.sigma_iso = sigma_iso
        self.sigma_line = sigma_line
        self.evaluations = 0

    @classmethod
    def from_config(cls, config: ExperimentConfig, rng: np.random.Generator) -> MapElites:
        return cls(
            archive=make_archive(config), rng=rng, initial_random=config.qd.initial_random,
            sigma_iso=config.variation.sigma_iso, sigma_line=config.variation.sigma_line,
        )  # fmt: skip

    def _random(self) -> np.ndarray:
        return self._rng.random(GENOTYPE_DIM)

    def ask(self) -> np.ndarray:
        """The next genotype to execute."""
        if self.evaluations < self.initial_random or len(self.archive) == 0:
            return self._random()
        a, b = self.archive.sample(2, self._rng)
        g = self.archive.genotypes
        return iso_line_dd(
            g[a][None], g[b][None], self._rng, sigma_iso=self.sigma_iso, sigma_line=self.sigma_line
        )[0]

    def tell(
        self, genotype: np.ndarray, fitness: float, descriptor: np.ndarray,
        extra: np.ndarray | None = None,
    ) -> AddResult:  # fmt: skip
        """Report one execution's measurements (``extra``: the archive's payload, e.g. the
        heading change); returns the archive's verdict."""
        g = validate_genotypes(genotype)[0]
        result = self.archive.add(g, fitness, descriptor, extra)
        self.evaluations += 1
        return result

    def metrics(self) -> ArchiveMetrics:
        return self.archive.metrics()

    def state(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "archive": self.archive.state(),
            "rng": copy.deepcopy(self._rng.bit_generator.state),
            "evaluations": self.evaluations,
            "initial_random": self.initial_random,
            "sigma_iso": self.sigma_iso,
            "sigma_line": self.sigma_line,
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> MapElites:
        if state.get("name") != cls.name:
            raise ValueError(f"state of {state.get('name')!r}, not of {cls.name!r}")
        rng = np.random.default_rng()
        rng.bit_generator.state = copy.deepcopy(state["rng"])
        loop = cls(
            archive=UnstructuredArchive.from_state(state["archive"]), rng=rng,
            initial_random=int(state["initial_random"]), sigma_iso=float(state["sigma_iso"]),
            sigma_line=float(state["sigma_line"]),
        )  # fmt: skip
        loop.evaluations = int(state["evaluations"])
        return loop


class RandomControllers(MapElites):
    """No learning: every genotype uniform in [0, 1]^24 (its archive shows what chance finds)."""

    name = "random"

    def ask(self) -> np.ndarray:
        return self._random()
