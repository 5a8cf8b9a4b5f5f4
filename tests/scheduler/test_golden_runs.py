"""The same seed gives the same run, byte for byte, as the code recorded before a change.

The files in ``tests/data/golden/`` are the ``metrics.csv`` of three short runs made with
``rfqd-rt run`` before the runtime was split into sub-packages (2026-12-25, commit 2f6bc1a):
a refactoring that changes any of them changed what the robot does. A change that means to
change a run regenerates them (the command is in each test's arguments) and says why.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from scheduler.cli import main
from tests.helpers import DATA, free_tcp_endpoint

SMALL = [
    "--set", "model.hidden_units=64", "--set", "model.max_epochs=10",
    "--set", "imagination.batch_size=64",
]  # fmt: skip
RUNS = {
    "rfqd-concurrent-s2": ["--variant", "rfqd", "--schedule", "concurrent"],
    "rfqd-sequential-s2": ["--variant", "rfqd", "--schedule", "sequential"],
    "no-da-s2": ["--variant", "no-da"],
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(RUNS))
def test_a_short_run_records_the_metrics_recorded_before(name: str, tmp_path: Path) -> None:
    folder = tmp_path / name
    argv = [
        "run", *RUNS[name], "--speed", "max", "--evaluations", "15", "--seed", "2", *SMALL,
        "--set", f'bus.listen=["{free_tcp_endpoint()}"]', "--run-dir", str(folder),
    ]  # fmt: skip
    assert main(argv) == 0
    recorded = (DATA / "golden" / f"{name}.csv").read_bytes()
    assert (folder / "metrics.csv").read_bytes() == recorded
