"""experiments/smoke.toml on a real Dask cluster, started as a user starts one: `dask
scheduler` and two `dask worker` processes on loopback. One worker is SIGKILLed mid-cell;
the grid still completes, every cell folder checks whole, and every cell that was not cut
gives the metrics.csv the local default gave (``tests/data/smoke/``, made with
``rfqd-rt experiment run experiments/smoke.toml``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from replay.integrity import check_run
from tests.helpers import DATA, ROOT, free_tcp_endpoint, wait_until

DASK = Path(sys.executable).with_name("dask")
CELLS = ("no-da-s0", "no-da-s1", "random-recovery-s0", "random-recovery-s1")


def _port() -> int:
    return int(free_tcp_endpoint().rsplit(":", 1)[1])


@pytest.fixture
def cluster(tmp_path: Path):  # type: ignore[no-untyped-def]
    """A scheduler and two single-threaded workers (each with its nanny), stopped after."""
    port = _port()
    address = f"tcp://127.0.0.1:{port}"
    logs = tmp_path / "dask-logs"
    logs.mkdir()
    processes = [subprocess.Popen(
        [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
         "--no-dashboard"], stdout=subprocess.DEVNULL,
        stderr=(logs / "scheduler.log").open("w"), cwd=ROOT,
    )]  # fmt: skip
    for i in range(2):
        processes.append(subprocess.Popen(
            [str(DASK), "worker", address, "--nthreads", "1", "--nworkers", "1",
             "--no-dashboard", "--name", f"w{i}"], stdout=subprocess.DEVNULL,
            stderr=(logs / f"worker-{i}.log").open("w"), cwd=ROOT,
        ))  # fmt: skip
    try:
        yield address
    finally:
        for process in reversed(processes):
            process.send_signal(signal.SIGINT)
        for process in reversed(processes):
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()


def _running_worker(out: Path) -> int | None:
    """The pid of a worker running a cell whose run has recorded an execution and not ended
    (its navigation has not started), if any."""
    for cell in CELLS:
        try:
            record = json.loads((out / "records" / f"{cell}.json").read_text())
            rows = (out / "cells" / cell / "metrics.csv").read_text().count("\n")
        except (OSError, ValueError):
            continue
        started_navigating = (out / "cells" / cell / "navigation").exists()
        if record.get("status") == "running" and rows >= 2 and not started_navigating:
            return int(record["worker_pid"])
    return None


@pytest.mark.slow
def test_a_dask_cluster_runs_the_smoke_grid_through_a_worker_killed_mid_cell(
    cluster: str, tmp_path: Path
) -> None:
    out = tmp_path / "smoke"
    grid = subprocess.Popen(
        [sys.executable, "-m", "scheduler.cli", "experiment", "run",
         str(ROOT / "experiments" / "smoke.toml"), "--out", str(out), "--cluster", cluster,
         "--progress-s", "600"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    killed: list[int] = []

    def kill_one_mid_cell() -> bool:
        pid = _running_worker(out)
        if pid is None:
            return grid.poll() is not None  # finished before any could be caught: fail below
        assert pid > 0  # never os.kill(0, ...): the whole process group
        assert pid != os.getpid()
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)
        return True

    wait_until(kill_one_mid_cell, "a worker running a cell", timeout_s=240, poll_s=0.1)
    output, _ = grid.communicate(timeout=600)
    assert killed, output
    assert grid.returncode == 0, output
    assert "4 of 4 cells done" in output
    cut = []
    for cell in CELLS:
        folder = out / "cells" / cell
        assert check_run(folder).whole, cell
        if (folder / "run-2.mcap").exists():  # resumed after its worker died
            cut.append(cell)
            continue
        assert (folder / "metrics.csv").read_bytes() == (
            DATA / "smoke" / f"{cell}.csv"
        ).read_bytes()
    assert len(cut) == 1, output
    assert (out / "results.csv").is_file()
