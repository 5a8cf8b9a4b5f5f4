"""The folder of one run, ``<recording.root>/<run-id>/``, and the per-execution metrics CSV.

Layout:

- ``config.toml``: the resolved configuration the run started with (``config-<k>.toml``:
  the one segment ``k`` of a resumed run ran under);
- ``run.mcap``: every bus message (``replay.mcap_file``); a resumed run records its
  ``k``-th segment into ``run-<k>.mcap``;
- ``checkpoint/``: the state after the latest execution (``replay.checkpoint``);
- ``metrics.csv``: one row per execution with the archive's metrics after it
  (:class:`MetricsCsv`);
- ``stopped.json``: how the latest segment ended (its stop reason, evaluations, simulated
  time), written once it has;
- ``report/``: what ``rfqd-rt report`` draws (``replay.report``).

Run ids are ``<UTC yyyymmdd-hhmmss>-<variant>-s<seed>``, with ``-2``, ``-3``... when that
folder exists: a run never writes into another run's folder.
"""

from __future__ import annotations

import csv
import datetime
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from rfqd_rt.config import ConfigError, ExperimentConfig, parse_recorded_config

__all__ = ["METRICS_COLUMNS", "MetricsCsv", "RunDirectory", "read_metrics", "repair_metrics"]


@dataclass(frozen=True, slots=True)
class RunDirectory:
    """Paths of one run's files."""

    path: Path

    @property
    def run_id(self) -> str:
        return self.path.name

    @property
    def config_path(self) -> Path:
        return self.path / "config.toml"

    @property
    def mcap_path(self) -> Path:
        """The first segment's recording."""
        return self.segment_path(1)

    def segment_path(self, segment: int) -> Path:
        """The recording of segment ``segment`` (1: the run as started, 2...: resumes)."""
        if segment < 1:
            raise ValueError(f"segment = {segment}: must be >= 1")
        return self.path / ("run.mcap" if segment == 1 else f"run-{segment}.mcap")

    def segment_config_path(self, segment: int) -> Path:
        return self.config_path if segment == 1 else self.path / f"config-{segment}.toml"

    def latest_config_path(self) -> Path:
        """The config of the run's latest segment (what a resume starts from)."""
        segment = 1
        while self.segment_config_path(segment + 1).exists():
            segment += 1
        return self.segment_config_path(segment)

    def recorded_config(self) -> ExperimentConfig:
        """The config the run's latest segment ran under, as recorded: a key added to
        rfqd-rt after it was written takes the value it ran with (``ADDED_KEYS``), not
        today's default, so a run recorded before such a key still reads against its own
        checkpoint (navigate, report and check refused every run of before 2026-12-18).

        Raises:
            ConfigError: the file does not parse here, with its path in the message.
        """
        path = self.latest_config_path()
        return parse_recorded_config(self.read_config_text(path), source=str(path))

    @staticmethod
    def read_config_text(path: Path) -> str:
        """A recorded config's text; :class:`ConfigError` (one line) when it cannot be read
        or is not UTF-8."""
        try:
            return path.read_text(encoding="utf-8")
        except UnicodeDecodeError as err:
            raise ConfigError(f"{path}: not UTF-8 text (byte {err.start})") from None
        except OSError as err:
            raise ConfigError(f"cannot read {path}: {err.strerror}") from None

    def segments(self) -> list[Path]:
        """The recordings present, in segment order."""
        found = []
        segment = 1
        while self.segment_path(segment).exists():
            found.append(self.segment_path(segment))
            segment += 1
        return found

    def last_segment(self) -> int:
        """The highest segment number any file of the folder belongs to (0: none yet).
        A segment that crashed before its first checkpoint still counts: the next one
        must not write over its recording."""
        highest = 1 if self.config_path.exists() or self.mcap_path.exists() else 0
        for path in self.path.glob("run-*.mcap"):
            highest = max(highest, _segment_number(path.stem, "run-"))
        for path in self.path.glob("config-*.toml"):
            highest = max(highest, _segment_number(path.stem, "config-"))
        return highest

    @property
    def checkpoint_path(self) -> Path:
        return self.path / "checkpoint"

    @property
    def report_path(self) -> Path:
        return self.path / "report"

    @property
    def stop_path(self) -> Path:
        return self.path / "stopped.json"

    def write_stop(self, record: Mapping[str, Any]) -> None:
        """How the latest segment ended, replaced atomically (what experiments read)."""
        tmp = self.stop_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(dict(record), indent=1, sort_keys=True), encoding="utf-8")
        tmp.replace(self.stop_path)

    def stop_record(self) -> dict[str, Any] | None:
        """:meth:`write_stop`'s record, or None if no segment has ended (or it is torn)."""
        try:
            record = json.loads(self.stop_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return record if isinstance(record, dict) else None

    @property
    def metrics_path(self) -> Path:
        return self.path / "metrics.csv"

    @classmethod
    def create(
        cls,
        root: Path,
        *,
        variant: str,
        seed: int,
        now: datetime.datetime | None = None,
    ) -> RunDirectory:
        """A new, empty run folder under ``root`` (created with its parents)."""
        stamp = (now or datetime.datetime.now(datetime.UTC)).strftime("%Y%m%d-%H%M%S")
        base = f"{stamp}-{variant}-s{seed}"
        root.mkdir(parents=True, exist_ok=True)
        for attempt in range(1, 1000):
            path = root / (base if attempt == 1 else f"{base}-{attempt}")
            try:
                path.mkdir()
            except FileExistsError:
                continue
            return cls(path)
        raise FileExistsError(f"{root}: 999 runs named {base}* already exist")

    @classmethod
    def at(cls, path: Path) -> RunDirectory:
        """A run folder chosen by the user (``--run-dir``): must not hold a run already."""
        if path.exists() and any(path.iterdir()):
            raise FileExistsError(
                f"run directory {path} is not empty: choose a new one, or continue that run "
                "with --resume"
            )
        path.mkdir(parents=True, exist_ok=True)
        return cls(path)

    @classmethod
    def existing(cls, path: Path) -> RunDirectory:
        """The folder of a recorded run (``--resume``, ``report``); it must hold config.toml."""
        directory = cls(Path(path))
        if not directory.path.is_dir():
            raise FileNotFoundError(f"no run directory at {path}")
        if not directory.config_path.is_file():
            raise FileNotFoundError(f"{path} is not a run directory (no config.toml in it)")
        return directory

    def write_config(self, mapping: Mapping[str, Any], segment: int = 1) -> None:
        """Save the resolved configuration (of ``segment``) as TOML."""
        self.segment_config_path(segment).write_text(tomli_w.dumps(dict(mapping)), encoding="utf-8")


METRICS_COLUMNS = (
    "episode", "evaluations", "outcome", "mode", "reason", "verdict", "fitness",
    "descriptor_x_m", "descriptor_y_m", "end_x_m", "end_y_m", "start_s", "end_s", "run_time_s",
    "archive_size", "coverage", "qd_score", "max_fitness", "mean_fitness", "model_version",
)  # fmt: skip


class MetricsCsv:
    """Appends one row per execution to ``metrics.csv`` and flushes it at once."""

    def __init__(self, path: Path) -> None:
        new = not path.exists()
        self._file = path.open("a", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._file, fieldnames=METRICS_COLUMNS)
        if new:
            self._writer.writeheader()
        self.rows = 0

    def append(self, row: Mapping[str, Any]) -> None:
        unknown = set(row) - set(METRICS_COLUMNS)
        if unknown:
            raise ValueError(f"metrics row: unknown columns {sorted(unknown)}")
        self._writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
        self._file.flush()
        self.rows += 1

    def close(self) -> None:
        self._file.close()


def _segment_number(stem: str, prefix: str) -> int:
    number = stem.removeprefix(prefix)
    return int(number) if number.isdigit() else 0


def repair_metrics(path: Path, executions: int) -> str | None:
    """Cut ``metrics.csv`` back to whole rows of its first ``executions`` executions (what a
    checkpoint says exists): a crash can tear the last row, and the next row would be glued
    onto it. Replaced atomically; returns what was dropped, or None if it was whole."""
    try:
        lines = path.read_bytes().decode("utf-8", errors="replace").split("\n")
    except FileNotFoundError:
        return None
    header, body, tail = lines[0], lines[1:-1], lines[-1]
    columns = next(csv.reader([header]), [])
    kept: list[str] = []
    for line in body:
        fields = next(csv.reader([line]), [])
        if (len(fields) != len(columns) or not fields[0].isdigit()
                or int(fields[0]) != len(kept) or len(kept) >= executions):  # fmt: skip
            break
        kept.append(line)
    dropped = len(body) - len(kept) + (1 if tail else 0)
    if not dropped:
        return None
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("".join(f"{line}\n" for line in [header, *kept]), encoding="utf-8")
    tmp.replace(path)
    return (f"{path.name}: kept its {len(kept)} whole rows, dropped {dropped} torn or not "
            "checkpointed")  # fmt: skip


def read_metrics(path: Path) -> list[dict[str, str]]:
    """The rows of a ``metrics.csv`` (values as text; empty for absent)."""
    if not path.exists():
        return []
    try:
        with path.open(newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start})") from None
