"""The real archive as the learner sees it: a copy kept by id, fed by deltas.

The daemon owns the real archive (its ``tell`` judges every execution). The learner needs
two things of it: the elites' genotypes, to re-predict them on every new model, and their
descriptors, to rank imagined candidates by novelty. So after every judged execution the
daemon sends an :class:`ArchiveDelta` (:class:`ArchiveDeltaTracker` computes it: the ids
that left and the entries that are new or changed), and the learner applies it to its
:class:`ArchiveReplica`. Each delta carries the archive's size afterwards, which the replica
checks, so a lost or reordered delta is noticed rather than silently diverging.

The replica orders its entries by id (their age), which is deterministic whatever order
the deltas' entries come in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfqd_rt.archive import UnstructuredArchive, knn_novelty

__all__ = ["ArchiveDelta", "ArchiveDeltaTracker", "ArchiveReplica", "ReplicaError"]


class ReplicaError(ValueError):
    """A delta that does not fit the replica (lost or out of order): re-sync needed."""


@dataclass(frozen=True, slots=True)
class ArchiveDelta:
    """What changed in the real archive: ids removed, entries added or changed."""

    removed_ids: np.ndarray  # (r,) int64
    ids: np.ndarray  # (u,) int64
    genotypes: np.ndarray  # (u, G)
    fitnesses: np.ndarray  # (u,)
    descriptors: np.ndarray  # (u, D)
    extras: np.ndarray  # (u, E)
    size: int  # entries in the archive after the change

    @classmethod
    def of_entries(cls, archive: UnstructuredArchive, positions: np.ndarray) -> ArchiveDelta:
        """The entries at ``positions`` of ``archive`` as upserts (nothing removed)."""
        return cls(
            removed_ids=np.empty(0, dtype=np.int64),
            ids=archive.ids[positions].astype(np.int64),
            genotypes=archive.genotypes[positions].copy(),
            fitnesses=archive.fitnesses[positions].copy(),
            descriptors=archive.descriptors[positions].copy(),
            extras=archive.extras[positions].copy(),
            size=len(archive),
        )


class ArchiveDeltaTracker:
    """The daemon's side: remembers what it sent, and says what changed since."""

    def __init__(self) -> None:
        self._sent: dict[int, tuple[float, bytes]] = {}

    def full(self, archive: UnstructuredArchive) -> ArchiveDelta:
        """Every entry (a re-sync): the learner's replica starts from this."""
        self._sent = self._signatures(archive)
        return ArchiveDelta.of_entries(archive, np.arange(len(archive)))

    def delta(self, archive: UnstructuredArchive) -> ArchiveDelta:
        """What changed since the last :meth:`delta` or :meth:`full`."""
        now = self._signatures(archive)
        removed = np.array(sorted(set(self._sent) - set(now)), dtype=np.int64)
        changed = [i for i, entry_id in enumerate(archive.ids.tolist())
                   if self._sent.get(entry_id) != now[entry_id]]  # fmt: skip
        self._sent = now
        upserts = ArchiveDelta.of_entries(archive, np.array(changed, dtype=np.int64))
        return ArchiveDelta(
            removed_ids=removed, ids=upserts.ids, genotypes=upserts.genotypes,
            fitnesses=upserts.fitnesses, descriptors=upserts.descriptors,
            extras=upserts.extras, size=len(archive),
        )  # fmt: skip

    @staticmethod
    def _signatures(archive: UnstructuredArchive) -> dict[int, tuple[float, bytes]]:
        rows = np.concatenate([archive.descriptors, archive.extras], axis=1)
        return {
            int(entry_id): (float(f), row.tobytes())
            for entry_id, f, row in zip(archive.ids, archive.fitnesses, rows, strict=True)
        }


class ArchiveReplica:
    """The learner's copy of the real archive (module docstring); ``k`` for novelty."""

    def __init__(self, *, genotype_dim: int, descriptor_dim: int, extra_dim: int, k: int) -> None:
        self.k = k
        self._dims = (genotype_dim, descriptor_dim, extra_dim)
        self._entries: dict[int, tuple[np.ndarray, float, np.ndarray, np.ndarray]] = {}
        self._arrays: tuple[np.ndarray, ...] | None = None

    @classmethod
    def like(cls, archive: UnstructuredArchive) -> ArchiveReplica:
        """An empty replica for archives shaped like ``archive``."""
        return cls(
            genotype_dim=archive.genotype_dim, descriptor_dim=archive.descriptor_dim,
            extra_dim=archive.extra_dim, k=archive.k,
        )  # fmt: skip

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        self._entries.clear()
        self._arrays = None

    def apply(self, delta: ArchiveDelta) -> None:
        """Apply ``delta``; raises :class:`ReplicaError` (and changes nothing) if it does not
        fit: an id to remove that is not here, or the wrong size afterwards."""
        missing = [int(i) for i in delta.removed_ids if int(i) not in self._entries]
        upserted = {int(i) for i in delta.ids}
        size = len(self._entries.keys() - set(delta.removed_ids.tolist()) | upserted)
        if missing or size != delta.size:
            raise ReplicaError(
                f"archive delta does not fit the learner's copy (missing ids {missing[:5]}, "
                f"size {size} after it, the daemon's is {delta.size}): re-sync needed"
            )
        for entry_id in delta.removed_ids.tolist():
            del self._entries[int(entry_id)]
        for i, entry_id in enumerate(delta.ids.tolist()):
            self._entries[int(entry_id)] = (
                np.array(delta.genotypes[i], dtype=np.float64), float(delta.fitnesses[i]),
                np.array(delta.descriptors[i], dtype=np.float64),
                np.array(delta.extras[i], dtype=np.float64),
            )  # fmt: skip
        self._arrays = None

    def _columns(self) -> tuple[np.ndarray, ...]:
        if self._arrays is None:
            g, d, e = self._dims
            order = sorted(self._entries)
            rows = [self._entries[i] for i in order]
            self._arrays = (
                np.array(order, dtype=np.int64),
                np.array([r[0] for r in rows]).reshape(-1, g),
                np.array([r[1] for r in rows], dtype=np.float64),
                np.array([r[2] for r in rows]).reshape(-1, d),
                np.array([r[3] for r in rows]).reshape(-1, e),
            )
        return self._arrays

    @property
    def ids(self) -> np.ndarray:
        return self._columns()[0]

    @property
    def genotypes(self) -> np.ndarray:
        return self._columns()[1]

    @property
    def fitnesses(self) -> np.ndarray:
        return self._columns()[2]

    @property
    def descriptors(self) -> np.ndarray:
        return self._columns()[3]

    @property
    def extras(self) -> np.ndarray:
        return self._columns()[4]

    def novelty(self, descriptors: np.ndarray) -> np.ndarray:
        """As :meth:`UnstructuredArchive.novelty`, against the replica's elites."""
        return knn_novelty(self.descriptors, np.asarray(descriptors, dtype=np.float64), self.k)
