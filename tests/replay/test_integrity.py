"""replay.integrity.check_run shown damage: every kind it claims to find, it finds.

The folder is ``tests/data/run-2f6bc1a/`` (a 12-evaluation RF-QD run), copied and damaged
one way per test; a copy left alone checks whole.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from replay.integrity import check_run
from replay.mcap_file import McapRecorder, read_recording
from tests.helpers import DATA

RECORDED = DATA / "run-2f6bc1a"


@pytest.fixture
def run(tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    shutil.copytree(RECORDED, folder)
    return folder


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines(keepends=True)


def test_an_untouched_folder_checks_whole(run: Path) -> None:
    found = check_run(run)
    assert found.whole, found.problems
    assert (found.executions, found.evaluations, found.segments) == (12, 12, 1)


def test_a_duplicated_execution_is_found(run: Path) -> None:
    lines = _lines(run / "metrics.csv")
    (run / "metrics.csv").write_text("".join([*lines[:5], lines[4], *lines[5:]]))
    assert any("numbers its executions" in p for p in check_run(run).problems)


def test_a_missing_row_is_found(run: Path) -> None:
    lines = _lines(run / "metrics.csv")
    (run / "metrics.csv").write_text("".join([*lines[:5], *lines[6:]]))
    problems = check_run(run).problems
    assert any("numbers its executions" in p for p in problems)


def test_a_torn_row_is_found(run: Path) -> None:
    text = (run / "metrics.csv").read_text()
    (run / "metrics.csv").write_text(text[:-25])
    assert any("torn or garbled" in p for p in check_run(run).problems)


def _rewrite(run: Path, change) -> None:  # type: ignore[no-untyped-def]
    """run.mcap written again with ``change(key, data) -> data`` applied to every message."""
    old = read_recording(run / "run.mcap", views=True)
    (run / "run.mcap").unlink()
    recorder = McapRecorder(run / "run.mcap")
    for m in old.messages:
        recorder.record(m.key, change(m.key, m.data), schema_name=m.schema_name, schema="{}",
                        log_time_s=m.log_time_s, publish_time_s=m.publish_time_s)  # fmt: skip
    recorder.close()


def test_an_archive_that_is_not_the_recorded_executions_is_found(run: Path) -> None:
    def worse_fitness(key: str, data: bytes) -> bytes:
        if not key.endswith("/episode"):
            return data
        episode = json.loads(data)
        if episode["index"] == 4:
            episode["fitness"] = -3.0
        return json.dumps(episode).encode()

    _rewrite(run, worse_fitness)
    assert check_run(run).segments == 1
    assert any("is not the recorded executions judged again" in p for p in check_run(run).problems)


def test_a_truncated_recording_is_found(run: Path) -> None:
    data = (run / "run.mcap").read_bytes()
    (run / "run.mcap").write_bytes(data[: len(data) // 3])
    found = check_run(run)
    assert found.torn_segments == 1
    assert any("recordings and metrics.csv disagree" in p for p in found.problems)


def test_a_corrupted_recording_is_found(run: Path) -> None:
    data = bytearray((run / "run.mcap").read_bytes())
    start = len(data) // 2
    data[start : start + 256] = bytes(b ^ 0xFF for b in data[start : start + 256])
    (run / "run.mcap").write_bytes(bytes(data))
    assert any("run.mcap is damaged" in p for p in check_run(run).problems)


def test_a_checkpoint_ahead_of_its_recording_is_found(run: Path, tmp_path: Path) -> None:
    from scheduler.cli import main
    from tests.helpers import free_tcp_endpoint

    ahead = tmp_path / "ahead"
    shutil.copytree(RECORDED, ahead)
    listen = f'bus.listen=["{free_tcp_endpoint()}"]'
    assert main(["run", "--resume", str(ahead), "--evaluations", "14", "--set", listen]) == 0
    shutil.rmtree(run / "checkpoint")
    shutil.copytree(ahead / "checkpoint", run / "checkpoint")
    assert any("is not the recorded executions judged again" in p for p in check_run(run).problems)
