"""The unstructured archive of Cully & Demiris (2018), as used by DA-QD and RF-QD.

No grid: elites are kept at least about ``l`` apart in descriptor space. A candidate with
descriptor ``d`` and fitness ``f`` is judged against the archive:

1. empty archive, or nearest elite strictly farther than ``l``: **added** (a new niche);
2. second-nearest elite closer than ``(1 - eps) * l``: **rejected** (too crowded);
3. otherwise it competes with its nearest elite ``nn`` by *exclusive epsilon-dominance* on
   (fitness, novelty) and **replaces** it only if all three hold::

       f >= f_nn - eps * |f_nn|
       n >= n_nn - eps * |n_nn|
       (f - f_nn) * |n_nn| > -(n - n_nn) * |f_nn|          (the C++ form of the cross term)

   else it is **rejected**.

Novelty is the mean distance to the ``k`` nearest elites. In the competition both the
candidate's and ``nn``'s novelty are measured against the same set, the archive without
``nn`` (the elite that would be replaced), with ``k`` capped at that set's size. When
that set is empty (``nn`` is the only elite) novelty says nothing and the candidate
replaces ``nn`` only if its fitness is strictly higher.

Positions (``index``) are rows of the array views and change when an entry is removed
(the last row moves into the hole). Every entry also has a stable ``id`` that never
changes while it lives, kept across :meth:`update`, and ``extra_dim`` numbers of payload
(``extras``) that travel with it but take no part in the rules (RF-QD keeps each elite's
heading change there; the imagined archive its disagreement too).
"""

# Long module: the storage and the archive's rules are one invariant, kept together.

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["AddResult", "AddStatus", "ArchiveMetrics", "UnstructuredArchive", "knn_novelty"]


def knn_novelty(elites: np.ndarray, descriptors: np.ndarray, k: int) -> np.ndarray:
    """Mean distance of each descriptor (m, D) to its ``k`` nearest of ``elites`` (n, D).

    Returns (m,); ``k`` is capped at n, and against no elites everything is infinitely novel.
    """
    n = len(elites)
    if n == 0:
        return np.full(len(descriptors), np.inf)
    k = min(k, n)
    dist, _ = cKDTree(elites).query(descriptors, k=k)
    return np.asarray(dist, dtype=np.float64).reshape(len(descriptors), k).mean(axis=1)


class AddStatus(enum.Enum):
    ADDED = "added"  # a new entry, at a new position
    KEPT = "kept"  # an updated entry that stays (at the end of the archive: positions move)
    REPLACED = "replaced"  # the candidate took a dominated neighbour's place
    REJECTED = "rejected"  # the candidate (or the updated entry) is not in the archive


@dataclass(frozen=True, slots=True)
class AddResult:
    """Outcome of judging one candidate; ``index``/``id`` are None when rejected."""

    status: AddStatus
    index: int | None = None
    id: int | None = None
    replaced_id: int | None = None

    @property
    def kept(self) -> bool:
        return self.status is not AddStatus.REJECTED


@dataclass(frozen=True, slots=True)
class ArchiveMetrics:
    """QD metrics of an archive.

    ``coverage`` is the fraction of the cells of the reference grid (``grid_cells`` per
    descriptor axis over ``[grid_low, grid_high]``) holding at least one elite, so it can be
    compared between runs and variants whatever their ``l``; elites outside the grid's
    range count in ``size`` but not in ``coverage``. ``qd_score`` is the sum over elites of
    ``fitness + fitness_offset``; with the offset pi each elite of the walking task counts
    in [0, pi].
    """

    size: int
    coverage: float
    max_fitness: float
    mean_fitness: float
    qd_score: float


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r}: must be a finite number > 0")


class UnstructuredArchive:
    """Elites (genotype, fitness, descriptor) kept about ``l`` apart; see the module doc."""

    def __init__(
        self,
        *,
        l: float,  # noqa: E741 (the name of the paper)
        k: int,
        eps: float,
        descriptor_dim: int,
        genotype_dim: int,
        grid_low: float = -0.5,
        grid_high: float = 0.5,
        grid_cells: int = 20,
        fitness_offset: float = math.pi,
        extra_dim: int = 0,
        capacity: int = 1024,
    ) -> None:
        _check_positive("l", l)
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise ValueError(f"k = {k!r}: must be an integer >= 1")
        if not (isinstance(eps, int | float) and 0.0 <= eps < 1.0):
            raise ValueError(f"eps = {eps!r}: must be in [0, 1)")
        for name, dim in (("descriptor_dim", descriptor_dim), ("genotype_dim", genotype_dim)):
            if not isinstance(dim, int) or isinstance(dim, bool) or dim < 1:
                raise ValueError(f"{name} = {dim!r}: must be an integer >= 1")
        if not (math.isfinite(grid_low) and math.isfinite(grid_high) and grid_low < grid_high):
            raise ValueError(f"grid_low, grid_high = {grid_low!r}, {grid_high!r}: need low < high")
        if not isinstance(grid_cells, int) or grid_cells < 1:
            raise ValueError(f"grid_cells = {grid_cells!r}: must be an integer >= 1")
        if not math.isfinite(fitness_offset):
            raise ValueError(f"fitness_offset = {fitness_offset!r}: must be finite")
        if not isinstance(extra_dim, int) or isinstance(extra_dim, bool) or extra_dim < 0:
            raise ValueError(f"extra_dim = {extra_dim!r}: must be an integer >= 0")
        self.l = float(l)
        self.k = k
        self.eps = float(eps)
        self.descriptor_dim = descriptor_dim
        self.genotype_dim = genotype_dim
        self.grid_low = float(grid_low)
        self.grid_high = float(grid_high)
        self.grid_cells = grid_cells
        self.fitness_offset = float(fitness_offset)
        self.extra_dim = extra_dim
        capacity = max(1, capacity)
        # One row per entry in every column; rows [0, size) are live.
        self._columns: dict[str, np.ndarray] = {
            "genotypes": np.empty((capacity, genotype_dim)),
            "fitnesses": np.empty(capacity),
            "descriptors": np.empty((capacity, descriptor_dim)),
            "ids": np.empty(capacity, dtype=np.int64),
            "extras": np.empty((capacity, extra_dim)),
        }
        self._size = 0
        self._next_id = 0

    # Internal shorthands for the columns used by the rules.
    @property
    def _fitnesses(self) -> np.ndarray:
        return self._columns["fitnesses"]

    @property
    def _descriptors(self) -> np.ndarray:
        return self._columns["descriptors"]

    @property
    def _ids(self) -> np.ndarray:
        return self._columns["ids"]

    # -- views ---------------------------------------------------------------------------------

    def __len__(self) -> int:
        return self._size

    def _view(self, array: np.ndarray) -> np.ndarray:
        view = array[: self._size]
        view.flags.writeable = False
        return view

    @property
    def genotypes(self) -> np.ndarray:
        """(n, genotype_dim), read-only; invalidated by the next change to the archive."""
        return self._view(self._columns["genotypes"])

    @property
    def fitnesses(self) -> np.ndarray:
        return self._view(self._fitnesses)

    @property
    def descriptors(self) -> np.ndarray:
        return self._view(self._descriptors)

    @property
    def ids(self) -> np.ndarray:
        return self._view(self._ids)

    @property
    def extras(self) -> np.ndarray:
        """(n, extra_dim) payload of each entry, read-only."""
        return self._view(self._columns["extras"])

    def index_of(self, entry_id: int) -> int:
        """Current position of the entry with stable id ``entry_id`` (KeyError if absent)."""
        hits = np.flatnonzero(self._ids[: self._size] == entry_id)
        if hits.size == 0:
            raise KeyError(f"no elite with id {entry_id}")
        return int(hits[0])

    # -- validation ----------------------------------------------------------------------------

    def _vector(self, name: str, value: Any, dim: int) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (dim,):
            raise ValueError(f"{name}: shape {arr.shape}, must be ({dim},)")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: contains NaN or infinite values")
        return arr

    @staticmethod
    def _scalar(name: str, value: Any) -> float:
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} = {value!r}: must be a number") from None
        if not math.isfinite(f):
            raise ValueError(f"{name} = {value!r}: must be finite")
        return f

    def _check_index(self, index: int) -> int:
        if not isinstance(index, int | np.integer) or not 0 <= index < self._size:
            raise IndexError(f"index {index!r} out of range for an archive of {self._size}")
        return int(index)

    # -- adding --------------------------------------------------------------------------------

    def _extra(self, value: Any) -> np.ndarray:
        if value is None:
            if self.extra_dim:
                raise ValueError(f"extra: this archive carries {self.extra_dim} numbers per entry")
            return np.empty(0)
        return self._vector("extra", value, self.extra_dim)

    def _append(self, row: dict[str, Any]) -> int:
        if self._size == len(self._fitnesses):
            for name, column in self._columns.items():
                self._columns[name] = np.concatenate([column, np.empty_like(column)])
        i = self._size
        self._write(i, row)
        self._size += 1
        return i

    def _write(self, i: int, row: dict[str, Any]) -> None:
        for name, value in row.items():
            self._columns[name][i] = value

    def _row(self, i: int) -> dict[str, Any]:
        return {name: column[i].copy() for name, column in self._columns.items()}

    def _squared_distances(self, descriptor: np.ndarray) -> np.ndarray:
        diff = self._descriptors[: self._size] - descriptor
        return np.einsum("ij,ij->i", diff, diff)

    def _judge(self, row: dict[str, Any]) -> AddResult:
        """Apply the rules to ``row`` (its id may be set already, as in :meth:`update`)."""
        n = self._size
        if n == 0:
            return self._append_new(row)
        d2 = self._squared_distances(row["descriptors"])
        nn = int(np.argmin(d2))
        if d2[nn] > self.l * self.l:
            return self._append_new(row)
        if n >= 2:
            second = np.partition(d2, 1)[1]
            if second < ((1.0 - self.eps) * self.l) ** 2:
                return AddResult(AddStatus.REJECTED)
        if not self._dominates(float(row["fitnesses"]), d2, nn):
            return AddResult(AddStatus.REJECTED)
        replaced = int(self._ids[nn])
        row = self._with_id(row)
        self._write(nn, row)
        return AddResult(AddStatus.REPLACED, nn, int(row["ids"]), replaced)

    def _with_id(self, row: dict[str, Any]) -> dict[str, Any]:
        if row.get("ids") is None:
            row = {**row, "ids": self._next_id}
            self._next_id += 1
        return row

    def _append_new(self, row: dict[str, Any]) -> AddResult:
        row = self._with_id(row)
        return AddResult(AddStatus.ADDED, self._append(row), int(row["ids"]))

    def _mean_of_k_smallest_distances(self, squared: np.ndarray, k: int) -> float:
        return float(np.sqrt(np.partition(squared, k - 1)[:k]).mean())

    def _dominates(self, fitness: float, d2: np.ndarray, nn: int) -> bool:
        """Exclusive epsilon-dominance of the candidate over elite ``nn`` (module doc)."""
        n = self._size
        f_nn = float(self._fitnesses[nn])
        k = min(self.k, n - 1)
        if k == 0:
            return fitness > f_nn
        # Both novelties against the archive without nn: mask nn out with an infinite distance.
        candidate = d2.copy()
        candidate[nn] = np.inf
        novelty = self._mean_of_k_smallest_distances(candidate, k)
        neighbour = self._squared_distances(self._descriptors[nn])
        neighbour[nn] = np.inf
        novelty_nn = self._mean_of_k_smallest_distances(neighbour, k)
        eps = self.eps
        return (
            fitness >= f_nn - eps * abs(f_nn)
            and novelty >= novelty_nn - eps * abs(novelty_nn)
            and (fitness - f_nn) * abs(novelty_nn) > -(novelty - novelty_nn) * abs(f_nn)
        )

    def add(
        self,
        genotype: np.ndarray,
        fitness: float,
        descriptor: np.ndarray,
        extra: np.ndarray | None = None,
    ) -> AddResult:
        """Judge one candidate (see the module doc); bad input raises and changes nothing."""
        row = {
            "genotypes": self._vector("genotype", genotype, self.genotype_dim),
            "fitnesses": self._scalar("fitness", fitness),
            "descriptors": self._vector("descriptor", descriptor, self.descriptor_dim),
            "extras": self._extra(extra),
            "ids": None,
        }
        return self._judge(row)

    def remove(self, index: int) -> None:
        """Drop the entry at ``index``; the last entry moves into its place."""
        i = self._check_index(index)
        last = self._size - 1
        if i != last:
            self._write(i, self._row(last))
        self._size = last

    def update(
        self, index: int, fitness: float, descriptor: np.ndarray, extra: np.ndarray | None = None
    ) -> AddResult:
        """Give entry ``index`` new measurements and re-judge it against the other elites.

        It keeps its genotype, its id (and its extras unless new ones are given); it may
        stay (``KEPT``, at a new position), take the place of a neighbour it dominates
        (``REPLACED``), or be dropped (``REJECTED``).
        """
        i = self._check_index(index)
        row = self._row(i)
        row["fitnesses"] = self._scalar("fitness", fitness)
        row["descriptors"] = self._vector("descriptor", descriptor, self.descriptor_dim)
        if extra is not None:
            row["extras"] = self._extra(extra)
        self.remove(i)
        result = self._judge(row)
        if result.status is AddStatus.ADDED:  # appended again under its own id: it stayed
            return AddResult(AddStatus.KEPT, result.index, result.id)
        return result

    # -- queries -------------------------------------------------------------------------------

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` positions drawn uniformly with replacement."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty archive")
        if not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n = {n!r}: must be an integer >= 0")
        return rng.integers(0, self._size, size=int(n))

    def nearest(self, descriptor: np.ndarray, n: int = 1) -> np.ndarray:
        """Positions of the ``n`` elites nearest to ``descriptor``, nearest first."""
        d = self._vector("descriptor", descriptor, self.descriptor_dim)
        if not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n = {n!r}: must be an integer >= 1")
        dist = np.sqrt(((self._descriptors[: self._size] - d) ** 2).sum(axis=1))
        n = min(int(n), self._size)
        if n == 0:
            return np.empty(0, dtype=np.int64)
        part = np.argpartition(dist, n - 1)[:n]
        return part[np.argsort(dist[part], kind="stable")]

    def novelty(self, descriptors: np.ndarray) -> np.ndarray:
        """Mean distance of each descriptor (m, D) to its k nearest elites; (m,).

        ``k`` is capped at the archive size; against an empty archive everything is
        infinitely novel. A descriptor that is itself in the archive counts its own entry.
        """
        d = np.asarray(descriptors, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != self.descriptor_dim:
            raise ValueError(f"descriptors: shape {d.shape}, must be (m, {self.descriptor_dim})")
        if not np.all(np.isfinite(d)):
            raise ValueError("descriptors: contains NaN or infinite values")
        return knn_novelty(self._descriptors[: self._size], d, self.k)

    def metrics(self) -> ArchiveMetrics:
        """Coverage, fitness statistics and QD score (see :class:`ArchiveMetrics`)."""
        n = self._size
        if n == 0:
            return ArchiveMetrics(0, 0.0, math.nan, math.nan, 0.0)
        f = self._fitnesses[:n]
        d = self._descriptors[:n]
        width = (self.grid_high - self.grid_low) / self.grid_cells
        cells = np.floor((d - self.grid_low) / width).astype(np.int64)
        inside = np.all((cells >= 0) & (cells < self.grid_cells), axis=1)
        occupied = len(np.unique(cells[inside], axis=0))
        return ArchiveMetrics(
            size=n,
            coverage=occupied / self.grid_cells**self.descriptor_dim,
            max_fitness=float(f.max()),
            mean_fitness=float(f.mean()),
            qd_score=float((f + self.fitness_offset).sum()),
        )

    # -- state ---------------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """Everything needed to rebuild the archive: numpy arrays and plain numbers."""
        n = self._size
        return {
            "params": {
                "l": self.l, "k": self.k, "eps": self.eps,
                "descriptor_dim": self.descriptor_dim, "genotype_dim": self.genotype_dim,
                "grid_low": self.grid_low, "grid_high": self.grid_high,
                "grid_cells": self.grid_cells, "fitness_offset": self.fitness_offset,
                "extra_dim": self.extra_dim,
            },
            "next_id": self._next_id,
            **{name: column[:n].copy() for name, column in self._columns.items()},
        }  # fmt: skip

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> UnstructuredArchive:
        """Rebuild an archive from :meth:`state` (entries restored as they were)."""
        n = len(state["fitnesses"])
        archive = cls(**dict(state["params"]), capacity=max(1, n))
        expected = {name: (n, *column.shape[1:]) for name, column in archive._columns.items()}
        columns = {}
        for name, shape in expected.items():
            default = np.empty((n, 0)) if name == "extras" else None  # states before extras
            value = np.asarray(state.get(name, default), dtype=archive._columns[name].dtype)
            if value.shape != shape:
                raise ValueError(f"archive state: {name} has shape {value.shape}, expected {shape}")
            columns[name] = value
        for name, value in columns.items():
            archive._columns[name][:n] = value
        archive._size = n
        archive._next_id = int(state["next_id"])
        return archive
