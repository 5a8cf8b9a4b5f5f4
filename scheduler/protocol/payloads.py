"""The binary payloads of the learner protocol, as safetensors blobs (never pickle).

- the **sync** (daemon -> learner, ``learner/sync``): everything a learner needs to serve a
  run segment: the daemon's resolved config, the session id and the next job number, the
  real archive, the replay buffer, the live model's weights and the imagination's state;
- **weights** (learner -> daemon, ``learner/weights``): a trained model, optimiser included,
  for the daemon's checkpoint and recording;
- **state** (learner -> daemon, ``learner/state``): the imagination's state for a checkpoint;
- **candidates** (learner -> daemon, ``learner/candidates``): the best few imagined
  candidates, what the daemon selects from if it loses its learner.

Every blob's metadata names its ``session`` and, for an answer, the job ``seq``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from replay.tensor_tree import dumps_tree, loads_tree
from rfqd_rt.archive_replica import ArchiveDelta
from rfqd_rt.imagination import Candidates

__all__ = [
    "SyncPayload",
    "Tagged",
    "compact_weights",
    "pack_candidates",
    "pack_sync",
    "pack_tagged",
    "unpack_candidates",
    "unpack_sync",
    "unpack_tagged",
]


@dataclass(frozen=True)
class SyncPayload:
    """What a learner starts a run segment from (module docstring)."""

    session: str
    next_seq: int  # the number of the first job that follows
    config_toml: str  # the daemon's resolved configuration
    episodes: int  # the buffer holds the transitions of episodes < episodes
    archive: ArchiveDelta  # every real elite
    buffer: dict[str, Any]  # TransitionBuffer.state(): a copy, packable on another thread
    weights: bytes | None  # the live model (None: none yet)
    model_version: int
    imagination: Mapping[str, Any] | None
    executed: np.ndarray  # (n, 24) every judged genotype
    tipped: np.ndarray  # (t, 24) those that tipped the robot (their neighbours are banned)


def _bytes_array(data: bytes | None) -> np.ndarray:
    return np.frombuffer(data or b"", dtype=np.uint8).copy()


def pack_sync(payload: SyncPayload) -> bytes:
    a = payload.archive
    tree = {
        "archive": {
            "ids": a.ids, "genotypes": a.genotypes, "fitnesses": a.fitnesses,
            "descriptors": a.descriptors, "extras": a.extras,
        },
        "buffer": payload.buffer,
        "weights": _bytes_array(payload.weights),
        "imagination": payload.imagination,
        "executed": np.asarray(payload.executed, dtype=np.float64).reshape(-1, 24),
        "tipped": np.asarray(payload.tipped, dtype=np.float64).reshape(-1, 24),
    }  # fmt: skip
    metadata = {
        "kind": "sync", "session": payload.session, "next_seq": str(payload.next_seq),
        "config": payload.config_toml, "episodes": str(payload.episodes),
        "model_version": str(payload.model_version), "archive_size": str(a.size),
        "has_weights": "1" if payload.weights is not None else "0",
    }  # fmt: skip
    return dumps_tree(tree, metadata)


def unpack_sync(data: bytes) -> SyncPayload:
    """The sync in ``data``; raises ValueError (one line) if it is not one."""
    tree, meta = loads_tree(data)
    if meta.get("kind") != "sync":
        raise ValueError(f"not a sync payload (kind {meta.get('kind')!r})")
    try:
        a = tree["archive"]
        ids = np.asarray(a["ids"], dtype=np.int64)
        archive = ArchiveDelta(
            removed_ids=np.empty(0, dtype=np.int64), ids=ids,
            genotypes=np.asarray(a["genotypes"]), fitnesses=np.asarray(a["fitnesses"]),
            descriptors=np.asarray(a["descriptors"]), extras=np.asarray(a["extras"]),
            size=int(meta["archive_size"]),
        )  # fmt: skip
        return SyncPayload(
            session=meta["session"], next_seq=int(meta["next_seq"]), config_toml=meta["config"],
            episodes=int(meta["episodes"]), archive=archive,
            buffer=tree["buffer"],
            weights=bytes(np.asarray(tree["weights"], dtype=np.uint8))
            if meta.get("has_weights") == "1" else None,
            model_version=int(meta["model_version"]), imagination=tree["imagination"],
            executed=np.asarray(tree["executed"], dtype=np.float64).reshape(-1, 24),
            tipped=np.asarray(tree.get("tipped", np.empty(0)), dtype=np.float64).reshape(-1, 24),
        )  # fmt: skip
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"sync payload damaged ({err})") from None


@dataclass(frozen=True)
class Tagged:
    """A binary answer of the learner: bytes, or a state tree, with its session and seq."""

    session: str
    seq: int
    model_version: int
    data: bytes | None = None
    tree: Mapping[str, Any] | None = None


def pack_tagged(
    kind: str,
    *,
    session: str,
    seq: int,
    model_version: int,
    data: bytes | None = None,
    tree: Mapping[str, Any] | None = None,
) -> bytes:
    """Weights (``data``) or a state (``tree``) tagged with what it answers."""
    body = {"data": _bytes_array(data), "tree": tree}
    meta = {"kind": kind, "session": session, "seq": str(seq), "model_version": str(model_version)}
    return dumps_tree(body, meta)


def unpack_tagged(kind: str, payload: bytes) -> Tagged:
    """The tagged answer of ``kind`` in ``payload``; raises ValueError otherwise."""
    tree, meta = loads_tree(payload)
    if meta.get("kind") != kind:
        raise ValueError(f"expected a {kind} payload, got {meta.get('kind')!r}")
    try:
        data = bytes(np.asarray(tree["data"], dtype=np.uint8))
        return Tagged(
            session=meta["session"], seq=int(meta["seq"]),
            model_version=int(meta["model_version"]), data=data or None, tree=tree["tree"],
        )  # fmt: skip
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{kind} payload damaged ({err})") from None


def pack_candidates(candidates: Candidates, *, session: str, model_version: int) -> bytes:
    tree = {
        "ids": candidates.ids.astype(np.int64), "genotypes": candidates.genotypes,
        "descriptors": candidates.descriptors, "fitness": candidates.fitness,
        "heading_change": candidates.heading_change, "disagreement": candidates.disagreement,
    }  # fmt: skip
    if candidates.predicted_std is not None:
        tree["predicted_std"] = candidates.predicted_std
    return pack_tagged("candidates", session=session, seq=0, model_version=model_version, tree=tree)


def unpack_candidates(payload: bytes) -> tuple[Candidates, Tagged]:
    tagged = unpack_tagged("candidates", payload)
    t = tagged.tree
    if t is None:
        raise ValueError("candidates payload without candidates")
    try:
        candidates = Candidates(
            ids=np.asarray(t["ids"], dtype=np.int64),
            genotypes=np.asarray(t["genotypes"], dtype=np.float64).reshape(-1, 24),
            descriptors=np.asarray(t["descriptors"], dtype=np.float64).reshape(-1, 2),
            fitness=np.asarray(t["fitness"], dtype=np.float64),
            heading_change=np.asarray(t["heading_change"], dtype=np.float64),
            disagreement=np.asarray(t["disagreement"], dtype=np.float64),
            predicted_std=(
                np.asarray(t["predicted_std"], dtype=np.float64) if "predicted_std" in t else None
            ),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"candidates payload damaged ({err})") from None
    return candidates, tagged


def compact_weights(weights: bytes) -> bytes:
    """Model weights without the optimiser state (a third of the size): what is recorded
    and shown; the checkpoint keeps the full weights for resuming."""
    import json

    import safetensors.numpy

    tensors = safetensors.numpy.load(weights)
    from replay.tensor_tree import safetensors_metadata

    metadata = safetensors_metadata(weights)
    metadata["optimizer"] = json.dumps({})
    kept = {k: v for k, v in tensors.items() if not k.startswith("optim.")}
    return safetensors.numpy.save(kept, metadata=metadata)
