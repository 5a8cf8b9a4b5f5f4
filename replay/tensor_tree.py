"""Nested state (dicts, lists, numpy arrays, plain values) as safetensors: tensors + JSON.

What the checkpoint stores and the learner's payloads carry: every array goes into a flat
``{path: array}`` map for :mod:`safetensors`, the rest stays JSON with ``{"__tensor__":
path}`` where an array was. Nothing is pickled.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np
import safetensors.numpy

__all__ = ["dumps_tree", "flatten", "loads_tree", "safetensors_metadata", "unflatten"]


def flatten(value: Any, path: str, tensors: dict[str, np.ndarray]) -> Any:
    """``value`` as JSON, its arrays moved into ``tensors`` under their path."""
    if isinstance(value, np.ndarray):
        tensors[path] = np.ascontiguousarray(value)
        return {"__tensor__": path}
    if isinstance(value, Mapping):
        return {str(k): flatten(v, f"{path}/{k}", tensors) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [flatten(v, f"{path}/{i}", tensors) for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        return value.item()
    return value


def unflatten(value: Any, tensors: Mapping[str, np.ndarray]) -> Any:
    """The inverse of :func:`flatten`."""
    if isinstance(value, dict):
        if set(value) == {"__tensor__"}:
            return tensors[value["__tensor__"]]
        return {k: unflatten(v, tensors) for k, v in value.items()}
    if isinstance(value, list):
        return [unflatten(v, tensors) for v in value]
    return value


def safetensors_metadata(data: bytes) -> dict[str, str]:
    """The ``__metadata__`` of a safetensors blob (its JSON header); raises ValueError."""
    try:
        size = int.from_bytes(data[:8], "little")
        header = json.loads(data[8 : 8 + size])
    except (ValueError, UnicodeDecodeError) as err:
        raise ValueError(f"not a safetensors blob ({err})") from None
    if not isinstance(header, dict):
        raise ValueError("not a safetensors blob (header is not an object)")
    return dict(header.get("__metadata__", {}) or {})


def dumps_tree(tree: Mapping[str, Any], metadata: Mapping[str, str] | None = None) -> bytes:
    """``tree`` as one safetensors blob; ``metadata`` (strings) goes into its header."""
    tensors: dict[str, np.ndarray] = {}
    body = flatten(tree, "t", tensors)
    meta = {**(metadata or {}), "tree": json.dumps(body)}
    return safetensors.numpy.save(tensors, metadata=meta)


def loads_tree(data: bytes) -> tuple[dict[str, Any], dict[str, str]]:
    """The tree and the metadata of :func:`dumps_tree`'s blob; raises ValueError if damaged."""
    try:
        tensors = safetensors.numpy.load(data)
        metadata = safetensors_metadata(data)
        tree = unflatten(json.loads(metadata.pop("tree")), tensors)
    except (KeyError, TypeError) as err:
        raise ValueError(f"not a state blob ({err})") from None
    except Exception as err:  # safetensors raises its own types for corrupt input
        if isinstance(err, ValueError):
            raise
        raise ValueError(f"not a state blob ({err})") from None
    return tree, metadata
