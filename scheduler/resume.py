"""``rfqd-rt run --resume runs/<id>``: the recorded config, the flags' changes, the checkpoint.

A resumed run runs under the configuration its latest segment recorded
(``config.toml``, or ``config-<k>.toml`` after earlier resumes). Flags and ``--set`` may
change the keys that do not shape the saved state (budgets, pacing, bus, watchdog,
recording: :data:`rfqd_rt.config.RESUME_OVERRIDABLE_KEYS` and ``_SECTIONS``); every change
is reported. Everything is checked before anything in the run directory is touched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from replay.checkpoint import Checkpoint, read_checkpoint
from replay.run_directory import RunDirectory, repair_metrics
from rfqd_rt.config import (
    RESUME_OVERRIDABLE_KEYS,
    RESUME_OVERRIDABLE_SECTIONS,
    ConfigError,
    ExperimentConfig,
    Override,
    config_to_mapping,
    dotted_keys,
    parse_recorded_config,
    resume_frozen_keys,
)

__all__ = ["ResumePlan", "plan_resume"]


@dataclass(frozen=True, slots=True)
class ResumePlan:
    directory: RunDirectory
    config: ExperimentConfig
    changes: list[str]  # "run.evaluations = 60 (recorded: 30)", one per changed key
    checkpoint: Checkpoint


def _allowed() -> str:
    keys = ", ".join(RESUME_OVERRIDABLE_KEYS)
    sections = ", ".join(f"{s}.*" for s in RESUME_OVERRIDABLE_SECTIONS)
    return f"{keys}, {sections}"


def plan_resume(path: Path, overrides: Sequence[Override]) -> ResumePlan:
    """Everything a resume needs, validated; raises FileNotFoundError, ConfigError or
    :class:`~replay.checkpoint.CheckpointError` with a one-line message otherwise."""
    directory = RunDirectory.existing(path)
    recorded_path = directory.latest_config_path()
    text = RunDirectory.read_config_text(recorded_path)
    try:
        recorded = parse_recorded_config(text, source=str(recorded_path))
    except ConfigError as err:
        raise ConfigError(
            f"--resume: the run's recorded config does not load here: {err}"
        ) from None
    config = parse_recorded_config(text, overrides, source=str(recorded_path))
    before, after = dotted_keys(config_to_mapping(recorded)), dotted_keys(config_to_mapping(config))
    frozen = resume_frozen_keys()
    changes = []
    for key in sorted(after):
        if after[key] == before.get(key):
            continue
        if key in frozen:
            raise ConfigError(
                f"--resume: {key} cannot change in a resumed run (the saved state depends on "
                f"it; recorded {before.get(key)!r}); a resume may change {_allowed()}"
            )
        changes.append(f"{key} = {after[key]!r} (recorded: {before.get(key)!r})")
    checkpoint = read_checkpoint(directory.checkpoint_path, config)
    repaired = repair_metrics(directory.metrics_path, checkpoint.progress.episodes)
    if repaired is not None:
        changes.append(repaired)
    return ResumePlan(directory=directory, config=config, changes=changes, checkpoint=checkpoint)
