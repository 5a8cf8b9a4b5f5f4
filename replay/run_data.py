"""One recorded run, loaded for a report: metrics, archive, trace, model and safety history.

Sources, all in the run folder (:class:`~replay.run_directory.RunDirectory`):

- ``metrics.csv``: one row per execution (the archive metrics after it, the run time);
- the checkpoint: the final real archive (the recording has episodes, not elites);
- every ``run*.mcap`` segment, in order: ``/state`` (the trace), ``/episode`` (which
  stretch of the trace explored or recovered; predictions), ``/model``, ``/safety``.
  MCAP log times are the run's clock, continuous over segments; ``/state`` and
  ``/episode`` times are the segment's loop clock, which is how the two are matched.

A segment whose writer was killed gives its complete chunks; an episode recorded twice
(the checkpoint's last one restored into the next segment) is counted once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from replay.checkpoint import CheckpointError, read_checkpoint
from replay.mcap_file import read_recording
from replay.run_directory import RunDirectory, read_metrics
from rfqd_rt import messages as msg
from rfqd_rt.archive import UnstructuredArchive
from rfqd_rt.config import ConfigError, ExperimentConfig

__all__ = ["RunData", "SafetyEvent", "Trace", "load_run"]

_TOPICS = {"state", "episode", "model", "safety"}
_MODES = ("standing", "explore", "recover")


@dataclass(frozen=True, slots=True)
class Trace:
    """The robot's estimated positions in the run frame, with what it was doing."""

    run_time_s: np.ndarray  # (n,)
    xy_m: np.ndarray  # (n, 2)
    distance_m: np.ndarray  # (n,)
    mode: np.ndarray  # (n,) index into ("standing", "explore", "recover")

    MODES = _MODES


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    run_time_s: float
    event: str
    cause: str


@dataclass
class RunData:
    """What a report draws (module docstring)."""

    directory: RunDirectory
    config: ExperimentConfig
    metrics: dict[str, np.ndarray]  # column -> values (NaN where empty)
    outcomes: list[str]  # metrics' outcome column
    modes: list[str]  # metrics' mode column
    archive: UnstructuredArchive | None
    archive_problem: str  # why there is no archive, when there is none
    trace: Trace
    episodes: list[msg.EpisodeMessage]
    episode_run_time_s: np.ndarray  # end of each episode, run time
    model: list[tuple[float, msg.ModelMessage]]  # (run time, message)
    safety: list[SafetyEvent]
    segments: int
    incomplete_segments: list[str] = field(default_factory=list)

    @property
    def run_id(self) -> str:
        return self.directory.run_id

    @property
    def label(self) -> str:
        return f"{self.config.run.variant} ({self.run_id})"


_NUMERIC = (
    "episode", "evaluations", "fitness", "descriptor_x_m", "descriptor_y_m", "end_x_m",
    "end_y_m", "run_time_s", "archive_size", "coverage", "qd_score", "max_fitness",
    "mean_fitness", "model_version", "start_s", "end_s",
)  # fmt: skip


def _metrics(rows: list[dict[str, str]], path: Path) -> dict[str, np.ndarray]:
    """The numeric columns; :class:`ConfigError` (one line) naming the row and the column
    of a value that is not a number."""

    def number(text: str | None, row: int, name: str) -> float:
        if text in (None, ""):
            return np.nan
        try:
            return float(text)
        except ValueError:
            raise ConfigError(
                f"report: {path}, row {row + 2}: {name} = {text!r} is not a number"
            ) from None

    return {
        name: np.array([number(r.get(name), i, name) for i, r in enumerate(rows)], dtype=float)
        for name in _NUMERIC
    }


def _load_config(directory: RunDirectory) -> ExperimentConfig:
    try:
        return directory.recorded_config()
    except ConfigError as err:
        raise ConfigError(f"report: {err}") from None


def _segment_trace(
    states: list[tuple[float, msg.StateMessage]], episodes: list[msg.EpisodeMessage]
) -> tuple[np.ndarray, ...]:
    """One segment's states, each labelled by the episode running at its (loop) time."""
    if not states:
        return np.empty(0), np.empty((0, 2)), np.empty(0), np.empty(0, dtype=int)
    loop_t = np.array([s.time_s for _, s in states])
    run_t = np.array([t for t, _ in states])
    xy = np.array([(s.pose.x_m, s.pose.y_m) for _, s in states])
    dist = np.array([s.distance_from_centre_m for _, s in states])
    mode = np.zeros(len(states), dtype=int)
    for e in episodes:
        inside = (loop_t >= e.start_s) & (loop_t <= e.end_s)
        mode[inside] = _MODES.index(e.mode)
    return run_t, xy, dist, mode


def load_run(path: Path) -> RunData:
    """Read the run at ``path``; raises FileNotFoundError / ConfigError in one line."""
    directory = RunDirectory.existing(path)
    config = _load_config(directory)
    rows = read_metrics(directory.metrics_path)
    archive, problem = None, ""
    try:
        archive = read_checkpoint(directory.checkpoint_path, config).algorithm.archive
    except CheckpointError as err:
        problem = str(err)
    run_t, xy, dist, mode = [], [], [], []
    episodes: dict[int, tuple[float, msg.EpisodeMessage]] = {}
    model: list[tuple[float, msg.ModelMessage]] = []
    safety: list[SafetyEvent] = []
    incomplete = []
    segments = directory.segments()
    for segment in segments:
        recording = read_recording(
            segment, keep=lambda key: key.rsplit("/", 1)[-1] in _TOPICS, attachments=False
        )
        if not recording.complete:
            incomplete.append(f"{segment.name}: {recording.problem or 'not finished'}")
        states: list[tuple[float, msg.StateMessage]] = []
        segment_episodes: list[msg.EpisodeMessage] = []
        foreign = 0
        for m in recording.messages:
            topic = m.key.rsplit("/", 1)[-1]
            try:
                if topic == "state":
                    states.append((m.log_time_s, msg.StateMessage.model_validate_json(m.data)))
                elif topic == "episode":
                    e = msg.EpisodeMessage.model_validate_json(m.data)
                    segment_episodes.append(e)
                    episodes.setdefault(e.index, (m.log_time_s, e))
                elif topic == "model":
                    model.append((m.log_time_s, msg.ModelMessage.model_validate_json(m.data)))
                elif topic == "safety":
                    s = msg.SafetyMessage.model_validate_json(m.data)
                    safety.append(SafetyEvent(m.log_time_s, s.event, s.cause))
            except ValidationError:  # another version's message: what can be read is
                foreign += 1
        if foreign:
            incomplete.append(f"{segment.name}: {foreign} messages of another rfqd-rt version "
                              "left out")  # fmt: skip
        for target, part in zip(
            (run_t, xy, dist, mode), _segment_trace(states, segment_episodes), strict=True
        ):
            target.append(part)
    ordered = [episodes[i] for i in sorted(episodes)]
    return RunData(
        directory=directory, config=config, metrics=_metrics(rows, directory.metrics_path),
        outcomes=[r.get("outcome", "") for r in rows], modes=[r.get("mode", "") for r in rows],
        archive=archive, archive_problem=problem,
        trace=Trace(
            run_time_s=np.concatenate(run_t) if run_t else np.empty(0),
            xy_m=np.concatenate(xy) if xy else np.empty((0, 2)),
            distance_m=np.concatenate(dist) if dist else np.empty(0),
            mode=np.concatenate(mode) if mode else np.empty(0, dtype=int),
        ),
        episodes=[e for _, e in ordered],
        episode_run_time_s=np.array([t for t, _ in ordered]),
        model=model, safety=safety, segments=len(segments), incomplete_segments=incomplete,
    )  # fmt: skip
