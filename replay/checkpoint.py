"""Checkpoints of a run, after every execution, and reading them back for ``--resume``.

A checkpoint is the folder ``<run>/checkpoint/``:

- ``state.safetensors``: the algorithm's state (real and imagined archives, generator
  states, counters, :meth:`rfqd_rt.algorithm.RFQD.state`) and the run's progress (episode
  numbering, run time, the run frame's origin, the robot's last pose, the last episode's
  messages) as tensors plus JSON metadata, with a SHA-256 of the tensors. Replaced
  atomically (write ``state.tmp``, fsync, rename): it is the commit point of a checkpoint;
- ``model-v<N>.safetensors``: the model's weights and optimiser state, written once per
  model version (they change only when retrained; none before the first model); the state
  file holds its SHA-256;
- ``transitions.f64`` (``transitions-<g>.f64`` after a compaction): the replay buffer as an
  append-only log of float64 rows (execution, state, action, next state); the state file
  says how many rows are committed, so rows of an execution whose checkpoint never committed
  are ignored (and cut on resume), and holds a CRC-32 of every appended chunk. Once the log
  holds a quarter more rows than the buffer keeps, the next checkpoint writes the buffer's
  rows into a new log file (its generation named in the state) and removes the old one
  after it commits: the log stays bounded.

Every execution appends a few tens of kilobytes and rewrites a state file the size of the
archives, instead of rewriting a buffer of up to 140 MB. Nothing is pickled: tensors,
JSON and raw float64. A checkpoint that is truncated, damaged, of another format, or taken
under a configuration that differs in a key the state depends on is refused with a one-line
:class:`CheckpointError`, and reading never modifies the run directory.
"""

# Long module: writing and reading one format, side by side.

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import safetensors.numpy

from replay.buffer import TransitionBuffer
from replay.tensor_tree import flatten, unflatten
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import (
    ExperimentConfig,
    added_keys_missing,
    config_to_mapping,
    dotted_keys,
    resume_frozen_keys,
)
from rfqd_rt.pose import Pose2D
from rfqd_rt.state import STATE_DIM
from rfqd_rt.transitions import ACTION_DIM

__all__ = [
    "CHECKPOINT_FORMAT_VERSION",
    "Checkpoint",
    "CheckpointError",
    "CheckpointWriteError",
    "CheckpointWriter",
    "RunProgress",
    "read_checkpoint",
]

CHECKPOINT_FORMAT_VERSION = 1
_FORMAT = "rfqd-rt-checkpoint"
STATE_FILE = "state.safetensors"
TRANSITIONS_FILE = "transitions.f64"  # generation 0's name (every checkpoint before 2026-12-25)
COMPACT_AT = 1.25  # the log is compacted past this many times the buffer's capacity


def transitions_file(generation: int) -> str:
    return TRANSITIONS_FILE if generation == 0 else f"transitions-{generation}.f64"


# One transition log row: execution index, state, action, next state.
_ROW = 1 + STATE_DIM + ACTION_DIM + STATE_DIM
_ROW_BYTES = _ROW * 8


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from; the message says why in one line."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (a full disk, a file-size limit...): the previous
    one is left as it was, usable; the message says so in one line."""


@dataclass(frozen=True, slots=True)
class RunProgress:
    """The run's side of a checkpoint (the algorithm's is :meth:`RFQD.state`)."""

    episodes: int  # executions done (judged or preempted): the next episode's index
    preempted: int
    run_time_s: float  # run time at the checkpoint, summed over the run's segments
    frame_origin: Pose2D  # the run frame's origin in the world (mocap) frame
    last_pose: Pose2D  # the robot's pose after the execution, in the run frame
    segment: int  # the recording segment being written (1: run.mcap)
    # The last execution's /episode and /archive messages as JSON: they are published
    # after the checkpoint commits, so a crash in between loses them from the recording
    # but not from here.
    last_episode_json: str | None = None
    last_archive_json: str | None = None

    @property
    def last_world_pose(self) -> Pose2D:
        return self.frame_origin.compose(self.last_pose)


@dataclass(frozen=True, slots=True)
class Checkpoint:
    """What :func:`read_checkpoint` restores."""

    algorithm: RFQD
    buffer: TransitionBuffer
    progress: RunProgress
    log_rows: int  # committed rows of the transitions log
    model_version: int | None  # of model-v<N>.safetensors (None: no model)
    log_generation: int = 0  # which transitions log (transitions_file)
    log_chunks: tuple[tuple[int, int], ...] = ()  # (end row, CRC-32); () before 2026-12-25
    model_sha256: str | None = None  # None before 2026-12-25: not checked


def _pose(value: Mapping[str, float]) -> Pose2D:
    return Pose2D(float(value["x_m"]), float(value["y_m"]), float(value["yaw_rad"]))


def _pose_dict(pose: Pose2D) -> dict[str, float]:
    return {"x_m": pose.x_m, "y_m": pose.y_m, "yaw_rad": pose.yaw_rad}


def _digest(tensors: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        array = tensors[name]
        h.update(f"{name}|{array.dtype.str}|{array.shape}|".encode())
        h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()


def _write_atomically(path: Path, data: bytes, *, fsync: bool) -> None:
    tmp = path.with_suffix(".tmp")
    try:
        with tmp.open("wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
    except OSError as err:
        err.filename = err.filename or str(path)  # which file the disk refused
        raise
    os.replace(tmp, path)
    if fsync:
        _fsync_directory(path.parent)


def _fsync_directory(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _model_file(version: int) -> str:
    return f"model-v{version}.safetensors"


# -- writing ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CheckpointWrite:
    """What one checkpoint cost."""

    duration_s: float
    state_bytes: int
    log_rows_appended: int
    model_written: bool


class CheckpointWriter:
    """Writes the checkpoints of one run into ``directory`` (module docstring)."""

    def __init__(
        self,
        directory: Path,
        config: ExperimentConfig,
        *,
        fsync: bool = True,
        resume_from: Checkpoint | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._config_json = json.dumps(config_to_mapping(config))
        self._fsync = fsync
        self._generation = 0
        self.log_rows = 0
        self._chunks: list[tuple[int, int]] = []  # (end row, CRC-32 of its bytes), committed
        self._buffer_added = 0  # buffer.total_added already in the log
        self._model_version: int | None = None  # on disk
        self._model_sha256: str | None = None
        if resume_from is not None:
            self._generation = resume_from.log_generation
            # Rows past the commit point belong to an execution whose checkpoint never
            # committed: cut them so the log and the state agree again.
            with self._log_path.open("r+b") as f:
                f.truncate(resume_from.log_rows * _ROW_BYTES)
            self.log_rows = resume_from.log_rows
            self._chunks = list(resume_from.log_chunks)
            if not self._chunks and self.log_rows:  # a checkpoint before the checksums
                with self._log_path.open("rb") as f:
                    self._chunks = [(self.log_rows, zlib.crc32(f.read()))]
            self._buffer_added = resume_from.buffer.total_added
            self._model_version = resume_from.model_version
            self._model_sha256 = resume_from.model_sha256
            if self._model_sha256 is None and self._model_version is not None:
                weights = (self.directory / _model_file(self._model_version)).read_bytes()
                self._model_sha256 = hashlib.sha256(weights).hexdigest()  # checked from now on
            for stale in self.directory.glob("transitions*.f64"):  # a compaction's leftover
                if stale.name != self._log_path.name:
                    stale.unlink(missing_ok=True)
        self.writes = 0

    @property
    def _log_path(self) -> Path:
        return self.directory / transitions_file(self._generation)

    def write(
        self, algorithm: RFQD, buffer: TransitionBuffer, progress: RunProgress
    ) -> CheckpointWrite:
        """Commit a checkpoint of ``algorithm``, ``buffer`` and ``progress``.

        Raises :class:`CheckpointWriteError` (one line) when the disk refuses a write; the
        previous checkpoint is then left committed and usable (an appended log tail past
        its rows is cut again, a half-written file never replaces a whole one).
        """
        committed = (self.log_rows, self._buffer_added, self._model_version,
                     self._model_sha256, list(self._chunks), self._generation)  # fmt: skip
        try:
            return self._write(algorithm, buffer, progress)
        except OSError as err:
            (self.log_rows, self._buffer_added, self._model_version, self._model_sha256,
             self._chunks, self._generation) = committed  # fmt: skip
            committed_rows = self.log_rows
            with contextlib.suppress(OSError), self._log_path.open("r+b") as f:
                f.truncate(committed_rows * _ROW_BYTES)
            for leftover in self.directory.glob("*.tmp"):
                leftover.unlink(missing_ok=True)
            where = Path(err.filename).name if err.filename else self.directory.name
            raise CheckpointWriteError(
                f"checkpoint: cannot write {where} in {self.directory}: "
                f"{err.strerror or err} (the previous checkpoint is kept, resume from it)",
            ) from None

    def _write(
        self, algorithm: RFQD, buffer: TransitionBuffer, progress: RunProgress
    ) -> CheckpointWrite:
        start = time.perf_counter()
        appended = self._append_transitions(buffer)
        old_log = self._compact(buffer)
        model_written = self._write_model(algorithm)
        tensors: dict[str, np.ndarray] = {}
        state = {
            "algorithm": flatten(algorithm.state(), "algorithm", tensors),
            "progress": {
                "episodes": progress.episodes, "preempted": progress.preempted,
                "run_time_s": progress.run_time_s,
                "frame_origin": _pose_dict(progress.frame_origin),
                "last_pose": _pose_dict(progress.last_pose), "segment": progress.segment,
                "last_episode_json": progress.last_episode_json,
                "last_archive_json": progress.last_archive_json,
            },
            "buffer": {"capacity": buffer.capacity, "total_added": buffer.total_added},
            "log_rows": self.log_rows,
            "log_generation": self._generation,
            "log_chunks": self._chunks,
            "model_version": self._model_version,
            "model_sha256": self._model_sha256,
        }  # fmt: skip
        metadata = {
            "format": _FORMAT,
            "format_version": str(CHECKPOINT_FORMAT_VERSION),
            "state": json.dumps(state),
            "config": self._config_json,
            "digest": _digest(tensors),
        }
        data = safetensors.numpy.save(tensors, metadata=metadata)
        _write_atomically(self.directory / STATE_FILE, data, fsync=self._fsync)
        if old_log is not None:  # the state now names the compacted log
            old_log.unlink(missing_ok=True)
        self._remove_old_models()
        self.writes += 1
        return CheckpointWrite(time.perf_counter() - start, len(data), appended, model_written)

    def _append_transitions(self, buffer: TransitionBuffer) -> int:
        new = buffer.total_added - self._buffer_added
        if new <= 0:
            return 0
        transitions, executions = buffer.newest(new)
        rows = np.concatenate(
            [executions[:, None].astype(np.float64), transitions.states, transitions.actions,
             transitions.next_states], axis=1,
        )  # fmt: skip
        data = np.ascontiguousarray(rows, dtype="<f8").tobytes()
        try:
            with self._log_path.open("ab") as f:
                f.write(data)
                if self._fsync:
                    f.flush()
                    os.fsync(f.fileno())
        except OSError as err:
            err.filename = err.filename or str(self._log_path)
            raise
        self._buffer_added = buffer.total_added
        self.log_rows += len(rows)
        self._chunks.append((self.log_rows, zlib.crc32(data)))
        return len(rows)

    def _compact(self, buffer: TransitionBuffer) -> Path | None:
        """Past :data:`COMPACT_AT` times the buffer's rows, the buffer's rows into the next
        generation's log (the state, written next, names it); returns the old log."""
        if self.log_rows <= COMPACT_AT * buffer.capacity:
            return None
        keep = buffer.capacity
        old = self._log_path
        data = old.read_bytes()[(self.log_rows - keep) * _ROW_BYTES : self.log_rows * _ROW_BYTES]
        self._generation += 1
        _write_atomically(self._log_path, data, fsync=self._fsync)
        self.log_rows, self._chunks = keep, [(keep, zlib.crc32(data))]
        return old

    def _write_model(self, algorithm: RFQD) -> bool:
        snapshot = algorithm.learning_snapshot()
        if snapshot is None or snapshot.model_version == self._model_version:
            return False
        path = self.directory / _model_file(snapshot.model_version)
        _write_atomically(path, snapshot.weights, fsync=self._fsync)
        self._model_version = snapshot.model_version
        self._model_sha256 = hashlib.sha256(snapshot.weights).hexdigest()
        return True

    def _remove_old_models(self) -> None:
        keep = None if self._model_version is None else _model_file(self._model_version)
        for path in self.directory.glob("model-v*.safetensors"):
            if path.name != keep:
                path.unlink(missing_ok=True)


# -- reading ----------------------------------------------------------------------------------


def _load_state_file(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(
            f"no checkpoint at {path}: the run ended before its first execution did "
            "(start a new run instead)"
        ) from None
    except OSError as err:
        raise CheckpointError(f"cannot read the checkpoint {path}: {err.strerror}") from None
    try:
        tensors = safetensors.numpy.load(data)
        header_size = int.from_bytes(data[:8], "little")
        metadata = json.loads(data[8 : 8 + header_size]).get("__metadata__", {})
    except Exception as err:  # safetensors raises its own error types for damaged input
        raise CheckpointError(f"checkpoint {path} is truncated or damaged ({err})") from None
    if metadata.get("format") != _FORMAT:
        raise CheckpointError(
            f"{path} is not an rfqd-rt checkpoint (format {metadata.get('format')!r})"
        )
    version = metadata.get("format_version")
    if version != str(CHECKPOINT_FORMAT_VERSION):
        raise CheckpointError(
            f"checkpoint {path} has format version {version}, this rfqd-rt reads version "
            f"{CHECKPOINT_FORMAT_VERSION}: resume it with the rfqd-rt that wrote it"
        )
    if _digest(tensors) != metadata.get("digest"):
        raise CheckpointError(f"checkpoint {path} is damaged (its checksum does not match)")
    return tensors, metadata


def _check_config(saved_json: str, config: ExperimentConfig, path: Path) -> None:
    saved = dotted_keys(json.loads(saved_json))
    current = dotted_keys(config_to_mapping(config))
    # A key added to rfqd-rt after the checkpoint was written ran at its value from before
    # it existed (rfqd_rt.config.ADDED_KEYS), whatever its default is now (a 2-hour cell
    # checkpointed before model.mirror_augment existed could not be resumed).
    recorded = added_keys_missing(saved) | saved
    frozen = resume_frozen_keys()
    absent = "<absent>"
    differing = [
        f"{k} = {recorded.get(k, absent)!r} in the checkpoint, {current.get(k, absent)!r} now"
        for k in sorted(set(recorded) | set(current))
        if k in frozen and recorded.get(k) != current.get(k)
    ]
    if differing:
        more = f" (and {len(differing) - 1} more)" if len(differing) > 1 else ""
        raise CheckpointError(
            f"checkpoint {path} was taken under another configuration: {differing[0]}{more}"
        )


def _read_transitions(
    directory: Path, rows: int, capacity: int, total_added: int, *, generation: int = 0,
    chunks: Sequence[Sequence[int]] = (),
) -> TransitionBuffer:  # fmt: skip
    path = directory / transitions_file(generation)
    try:
        data = path.read_bytes()[: rows * _ROW_BYTES]
    except FileNotFoundError:
        data = b""
    except OSError as err:
        raise CheckpointError(f"checkpoint {directory}: cannot read {path.name}: "
                              f"{err.strerror}") from None  # fmt: skip
    if len(data) < rows * _ROW_BYTES:
        raise CheckpointError(
            f"checkpoint {directory}: {path.name} holds {len(data) // _ROW_BYTES} transitions, "
            f"the checkpoint committed {rows}: the log is truncated"
        )
    start = 0
    for end_row, crc in chunks:  # none before 2026-12-25: nothing to check against
        if zlib.crc32(data[start * _ROW_BYTES : end_row * _ROW_BYTES]) != crc:
            raise CheckpointError(
                f"checkpoint {directory}: {path.name} is damaged (rows {start}-{end_row - 1} "
                "do not match their checksum)"
            )
        start = end_row
    held = min(rows, capacity)
    table = np.frombuffer(data, dtype="<f8", count=held * _ROW, offset=(rows - held) * _ROW_BYTES)
    table = table.reshape(held, _ROW).copy()
    s, a = 1, 1 + STATE_DIM
    n = a + ACTION_DIM
    return TransitionBuffer.from_state(
        {
            "capacity": capacity, "executions": table[:, 0].astype(np.int64),
            "states": table[:, s:a], "actions": table[:, a:n], "next_states": table[:, n:],
            "total_added": total_added,
        }
    )  # fmt: skip


def read_checkpoint(directory: Path, config: ExperimentConfig) -> Checkpoint:
    """The checkpoint in ``directory`` restored under ``config``; never writes anything.

    Raises :class:`CheckpointError` (one line) when it is missing, truncated, damaged, of
    another format version, or was taken under a configuration that differs from
    ``config`` in a key the state depends on (see :func:`rfqd_rt.config.resume_frozen_keys`).
    """
    directory = Path(directory)
    path = directory / STATE_FILE
    tensors, metadata = _load_state_file(path)
    _check_config(metadata.get("config", "{}"), config, path)
    try:
        state = json.loads(metadata["state"])
        model_version = state["model_version"]
        weights = None
        if model_version is not None:
            model_path = directory / _model_file(int(model_version))
            try:
                weights = model_path.read_bytes()
            except FileNotFoundError:
                raise CheckpointError(
                    f"checkpoint {directory}: {model_path.name} is missing"
                ) from None
            except OSError as err:
                raise CheckpointError(f"checkpoint {directory}: cannot read {model_path.name}: "
                                      f"{err.strerror}") from None  # fmt: skip
            expected = state.get("model_sha256")  # None before 2026-12-25: not checked
            if expected is not None and hashlib.sha256(weights).hexdigest() != expected:
                raise CheckpointError(
                    f"checkpoint {directory}: {model_path.name} is damaged (its checksum does "
                    "not match)"
                )
        algorithm = RFQD.from_state(config, unflatten(state["algorithm"], tensors), weights)
        generation = int(state.get("log_generation", 0))
        chunks = tuple((int(e), int(c)) for e, c in state.get("log_chunks", []))
        buffer = _read_transitions(
            directory, int(state["log_rows"]), int(state["buffer"]["capacity"]),
            int(state["buffer"]["total_added"]), generation=generation, chunks=chunks,
        )  # fmt: skip
        p = state["progress"]
        progress = RunProgress(
            episodes=int(p["episodes"]), preempted=int(p["preempted"]),
            run_time_s=float(p["run_time_s"]), frame_origin=_pose(p["frame_origin"]),
            last_pose=_pose(p["last_pose"]), segment=int(p["segment"]),
            last_episode_json=p["last_episode_json"], last_archive_json=p["last_archive_json"],
        )  # fmt: skip
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"checkpoint {path} cannot be restored: {err}") from None
    return Checkpoint(
        algorithm=algorithm, buffer=buffer, progress=progress,
        log_rows=int(state["log_rows"]),
        model_version=None if model_version is None else int(model_version),
        log_generation=generation, log_chunks=chunks, model_sha256=state.get("model_sha256"),
    )  # fmt: skip
