"""The algorithm's types to and from the learner protocol's JSON messages.

Each pair sits side by side, one direction under the other, so that a field added to one is
seen missing from the other (the tests round-trip every pair). The daemon's side
(:mod:`scheduler.learner.client`) and the learner's (:mod:`scheduler.learner.node`) both
convert here; the binary payloads are :mod:`scheduler.protocol.payloads`'.
"""

from __future__ import annotations

import numpy as np

from rfqd_rt.archive_replica import ArchiveDelta
from rfqd_rt.controller import GENOTYPE_DIM
from rfqd_rt.imagination import Candidates
from rfqd_rt.learning import Selection
from rfqd_rt.qd import REAL_EXTRAS
from scheduler.protocol import learner as proto

__all__ = [
    "candidates_block",
    "candidates_from_block",
    "delta_from_message",
    "delta_message",
    "empty_candidates",
    "select_outcome",
    "selection_from_outcome",
]


def candidates_block(candidates: Candidates) -> proto.CandidatesBlock:
    """Candidates (n of them) as the message block of a shortlist."""
    return proto.CandidatesBlock(
        ids=candidates.ids.tolist(), genotypes=candidates.genotypes.tolist(),
        descriptors_m=[tuple(d) for d in candidates.descriptors.tolist()],
        fitness=candidates.fitness.tolist(), heading_change_rad=candidates.heading_change.tolist(),
        disagreement_m=candidates.disagreement.tolist(),
        predicted_std_m=(
            None if candidates.predicted_std is None else candidates.predicted_std.tolist()
        ),
    )  # fmt: skip


def candidates_from_block(block: proto.CandidatesBlock) -> Candidates:
    """The block back as candidates: genotypes (n, 24), descriptors (n, 2), the rest (n,)."""
    return Candidates(
        ids=np.array(block.ids, dtype=np.int64),
        genotypes=np.array(block.genotypes, dtype=np.float64).reshape(-1, GENOTYPE_DIM),
        descriptors=np.array(block.descriptors_m, dtype=np.float64).reshape(-1, 2),
        fitness=np.array(block.fitness, dtype=np.float64),
        heading_change=np.array(block.heading_change_rad, dtype=np.float64),
        disagreement=np.array(block.disagreement_m, dtype=np.float64),
        predicted_std=(
            None if block.predicted_std_m is None
            else np.array(block.predicted_std_m, dtype=np.float64)
        ),
    )  # fmt: skip


def empty_candidates() -> Candidates:
    """No candidates (what a daemon selects from before its learner sent any)."""
    empty = np.empty(0)
    return Candidates(
        ids=np.empty(0, dtype=np.int64), genotypes=np.empty((0, GENOTYPE_DIM)),
        descriptors=np.empty((0, 2)), fitness=empty, heading_change=empty, disagreement=empty,
    )  # fmt: skip


def select_outcome(selection: Selection) -> proto.SelectOutcome:
    """The BSP's choice (or that nothing was chosen) as the answer to a select job."""
    chosen = None
    if selection.chosen:
        assert selection.genotype is not None
        assert selection.predicted_descriptor is not None
        chosen = proto.ChosenCandidate(
            candidate_id=int(selection.candidate_id or 0),
            genotype=selection.genotype.tolist(),
            predicted_descriptor_m=tuple(selection.predicted_descriptor.tolist()),
            predicted_fitness=float(selection.predicted_fitness or 0.0),
            disagreement_m=float(selection.disagreement or 0.0),
            predicted_std_m=selection.predicted_std,
            exploration=float(selection.exploration or 0.0), is_safe=selection.is_safe,
        )  # fmt: skip
    return proto.SelectOutcome(offered=selection.offered, safe=selection.safe, chosen=chosen)


def selection_from_outcome(outcome: object) -> Selection | None:
    """A select job's answer as the BSP's selection; None for any other outcome."""
    if not isinstance(outcome, proto.SelectOutcome):
        return None
    c = outcome.chosen
    if c is None:
        return Selection(offered=outcome.offered, safe=outcome.safe)
    return Selection(
        offered=outcome.offered, safe=outcome.safe, candidate_id=c.candidate_id,
        genotype=np.array(c.genotype), predicted_descriptor=np.array(c.predicted_descriptor_m),
        predicted_fitness=c.predicted_fitness, disagreement=c.disagreement_m,
        predicted_std=c.predicted_std_m, exploration=c.exploration, is_safe=c.is_safe,
    )  # fmt: skip


def delta_message(delta: ArchiveDelta) -> proto.ArchiveDeltaMessage:
    """A change of the real archive as the message the learner's replica applies."""
    return proto.ArchiveDeltaMessage(
        removed_ids=delta.removed_ids.tolist(), ids=delta.ids.tolist(),
        genotypes=delta.genotypes.tolist(), fitnesses=delta.fitnesses.tolist(),
        descriptors_m=[tuple(d) for d in delta.descriptors.tolist()],
        extras=delta.extras.tolist(), size=delta.size,
    )  # fmt: skip


def delta_from_message(message: proto.ArchiveDeltaMessage) -> ArchiveDelta:
    """The message back as the archive's change: genotypes (n, 24), descriptors (n, 2),
    extras (n, len(REAL_EXTRAS))."""
    return ArchiveDelta(
        removed_ids=np.array(message.removed_ids, dtype=np.int64),
        ids=np.array(message.ids, dtype=np.int64),
        genotypes=np.array(message.genotypes, dtype=np.float64).reshape(-1, GENOTYPE_DIM),
        fitnesses=np.array(message.fitnesses, dtype=np.float64),
        descriptors=np.array(message.descriptors_m, dtype=np.float64).reshape(-1, 2),
        extras=np.array(message.extras, dtype=np.float64).reshape(-1, len(REAL_EXTRAS)),
        size=message.size,
    )
