"""replay.run_directory: run ids, refusal to reuse a folder, the metrics CSV."""

from __future__ import annotations

import csv
import datetime
from pathlib import Path

import pytest

from replay.run_directory import METRICS_COLUMNS, MetricsCsv, RunDirectory

NOON = datetime.datetime(2026, 12, 12, 12, 0, 0, tzinfo=datetime.UTC)


def test_run_ids_are_time_variant_seed_and_never_collide(tmp_path: Path) -> None:
    first = RunDirectory.create(tmp_path / "runs", variant="rfqd", seed=3, now=NOON)
    second = RunDirectory.create(tmp_path / "runs", variant="rfqd", seed=3, now=NOON)
    assert first.run_id == "20261212-120000-rfqd-s3"
    assert second.run_id == "20261212-120000-rfqd-s3-2"
    assert first.mcap_path == first.path / "run.mcap"


def test_a_chosen_folder_must_be_new_or_empty(tmp_path: Path) -> None:
    assert RunDirectory.at(tmp_path / "new").path.is_dir()
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "metrics.csv").write_text("x")
    with pytest.raises(FileExistsError, match="is not empty"):
        RunDirectory.at(tmp_path / "used")


def test_metrics_rows_are_flushed_as_written(tmp_path: Path) -> None:
    path = tmp_path / "metrics.csv"
    metrics = MetricsCsv(path)
    metrics.append({"episode": 0, "evaluations": 1, "qd_score": 1.5, "max_fitness": None})
    rows = list(csv.DictReader(path.open()))  # readable before close: a crash keeps it
    assert rows == [
        {c: "" for c in METRICS_COLUMNS} | {"episode": "0", "evaluations": "1", "qd_score": "1.5"}
    ]
    with pytest.raises(ValueError, match="unknown columns"):
        metrics.append({"episodes": 1})
    metrics.close()
