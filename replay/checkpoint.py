"""Checkpoints of a run, after every execution, and reading them back for ``--resume``.

A checkpoint is the folder ``<run>/checkpoint/``:

- ``state.safetensors``: the algorithm's state (real and imagined archives, generator
  states, counters, :meth:`rfqd_rt.algorithm.RFQD.state`) and the run's progress (episode
  numbering, run time, the run frame's origin, the robot's last pose, the last episode's
  messages) as tensors plus JSON metadata, with a SHA-256 of the tensors. Replaced
  atomically (write ``state.tmp``, fsync, rename): it is the commit point of a checkpoint;
- ``model-v<N>.safetensors``: the model's weights and optimiser state, written once per
  model version (they change only when retrained; none before the first model);
- ``transitions.f64``: the replay buffer as an append-only log of float64 rows
  (execution, state, action, next state); the state file says how many rows are committed,
  so rows of an execution whose checkpoint never committed are ignored (and cut on resume).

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
from collections.abc import Mapping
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
TRANSITIONS_FILE = "transitions.f64"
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
    log_rows: int  # committed rows of transitions.f64
    model_version: int | None  # of model-v<N>.safetensors (None: no model)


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
        self._log_path = self.directory / TRANSITIONS_FILE
        self.log_rows = 0
        self._buffer_added = 0  # buffer.total_added already in the log
        self._model_version: int | None = None  # on disk
        if resume_from is not None:
            # Rows past the commit point belong to an execution whose checkpoint never
            # committed: cut them so the log and the state agree again.
            with self._log_path.open("r+b") as f:
                f.truncate(resume_from.log_rows * _ROW_BYTES)
            self.log_rows = resume_from.log_rows
            self._buffer_added = resume_from.buffer.total_added
            self._model_version = resume_from.model_version
        self.writes = 0

    def write(
        self, algorithm: RFQD, buffer: TransitionBuffer, progress: RunProgress
    ) -> CheckpointWrite:
        """Commit a checkpoint of ``algorithm``, ``buffer`` and ``progress``.

        Raises :class:`CheckpointWriteError` (one line) when the disk refuses a write; the
        previous checkpoint is then left committed and usable (an appended log tail past
        its rows is cut again, a half-written file never replaces a whole one).
        """
        committed_rows, committed_added = self.log_rows, self._buffer_added
        committed_model = self._model_version
        try:
            return self._write(algorithm, buffer, progress)
        except OSError as err:
            self.log_rows, self._buffer_added = committed_rows, committed_added
            self._model_version = committed_model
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
            "model_version": self._model_version,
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
        try:
            with self._log_path.open("ab") as f:
                f.write(np.ascontiguousarray(rows, dtype="<f8").tobytes())
                if self._fsync:
                    f.flush()
                    os.fsync(f.fileno())
        except OSError as err:
            err.filename = err.filename or str(self._log_path)
            raise
        self._buffer_added = buffer.total_added
        self.log_rows += len(rows)
        return len(rows)

    def _write_model(self, algorithm: RFQD) -> bool:
        snapshot = algorithm.learning_snapshot()
        if snapshot is None or snapshot.model_version == self._model_version:
            return False
        path = self.directory / _model_file(snapshot.model_version)
        _write_atomically(path, snapshot.weights, fsync=self._fsync)
        self._model_version = snapshot.model_version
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
    directory: Path, rows: int, capacity: int, total_added: int
) -> TransitionBuffer:
    path = directory / TRANSITIONS_FILE
    size = path.stat().st_size if path.exists() else 0
    if size < rows * _ROW_BYTES:
        raise CheckpointError(
            f"checkpoint {directory}: {TRANSITIONS_FILE} holds {size // _ROW_BYTES} transitions, "
            f"the checkpoint committed {rows}: the log is truncated"
        )
    held = min(rows, capacity)
    table = np.fromfile(path, dtype="<f8", count=held * _ROW, offset=(rows - held) * _ROW_BYTES)
    table = table.reshape(held, _ROW)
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
        algorithm = RFQD.from_state(config, unflatten(state["algorithm"], tensors), weights)
        buffer = _read_transitions(
            directory, int(state["log_rows"]), int(state["buffer"]["capacity"]),
            int(state["buffer"]["total_added"]),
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
    )  # fmt: skip
