"""A run folder recorded by an earlier rfqd-rt still resumes, reports and navigates.

``tests/data/run-2f6bc1a/`` is a 12-evaluation RF-QD run recorded at commit 2f6bc1a
(2026-12-25, before the runtime's split and the replaced keys: its config names
``watchdog.tip_horizon_s`` and ``navigation.censor_collisions``), made with::

    rfqd-rt run --variant rfqd --speed max --evaluations 12 --seed 3 \\
        --set model.hidden_units=32 --set model.max_epochs=5 --set imagination.batch_size=32 \\
        --set 'recording.rates=["mocap=5", "state=5", "joints=2", "command=2"]' \\
        --set recording.foxglove=false
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from replay.integrity import check_run
from replay.run_directory import read_metrics
from scheduler.cli import main
from tests.helpers import DATA, free_tcp_endpoint

RECORDED = DATA / "run-2f6bc1a"


@pytest.fixture
def old_run(tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    shutil.copytree(RECORDED, folder)
    return folder


@pytest.mark.slow
def test_an_old_run_folder_resumes_reports_and_navigates(
    old_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert "tip_horizon_s" in (old_run / "config.toml").read_text(encoding="utf-8")
    listen = f'bus.listen=["{free_tcp_endpoint()}"]'
    assert main(["run", "--resume", str(old_run), "--evaluations", "14", "--set", listen]) == 0
    rows = read_metrics(old_run / "metrics.csv")
    assert int(rows[-1]["evaluations"]) == 14
    assert [int(r["episode"]) for r in rows] == list(range(len(rows)))
    assert (old_run / "run-2.mcap").is_file()
    assert check_run(old_run).whole
    assert main(["report", str(old_run)]) == 0
    assert (old_run / "report" / "summary.txt").is_file()
    navigated = [
        "navigate", str(old_run), "--trials", "1", "--set", "navigation.max_actions=2",
    ]  # fmt: skip
    assert main(navigated) == 0
    assert "trials reached the goal" in capsys.readouterr().out
