"""The short form of ``bench/reliability/chaos.py``: SIGKILLs of a concurrent RF-QD run, each
resumed.

Three SIGKILLs of the daemon (after 3, 6 and 9 recorded executions) and one of its learner
alone; every resume succeeds, the run finishes, and :func:`replay.integrity.check_run`
finds the folder whole. The waits are on the run's own files and processes, with generous
bounds, never on a timing under test.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from replay.integrity import check_run
from replay.run_directory import read_metrics
from tests.helpers import ROOT, SMALL_RUN_FLAGS, bench_module, free_tcp_endpoint

WAIT_S = 300.0
learner_of = bench_module("chaos").learner_of  # the bench's, so both find it the same way
SMALL = SMALL_RUN_FLAGS


def daemon(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "scheduler.cli", *args,
         "--set", f'bus.listen=["{free_tcp_endpoint()}"]'],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def wait_for(condition, what: str, process: subprocess.Popen) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        if condition():
            return
        if process.poll() is not None:
            pytest.fail(f"the daemon exited ({process.returncode}) before {what}: "
                        f"{process.communicate()[1][-1500:]}")  # fmt: skip
        time.sleep(0.1)
    pytest.fail(f"never saw {what}")


def the_learner_of(process: subprocess.Popen) -> int:
    """The daemon's learner pid, once it is up: one look-up per try, so the pid returned is
    the pid found (never a second look-up that may find nothing)."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        pid = learner_of(process.pid)
        if pid is not None:
            return pid
        if process.poll() is not None:
            pytest.fail(f"the daemon exited ({process.returncode}) before its learner came up")
        time.sleep(0.1)
    pytest.fail("never saw its learner")


def executions(run_dir: Path) -> int:
    try:
        return len(read_metrics(run_dir / "metrics.csv"))
    except (OSError, ValueError):
        return 0


@pytest.mark.slow
def test_three_daemon_kills_and_a_learner_kill_leave_a_whole_run(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    process = daemon("run", "--speed", "max", "--seed", "2", "--evaluations", "14",
                     "--run-dir", str(run_dir), *SMALL)  # fmt: skip
    kills = 0
    for at in (3, 6, 9):
        wait_for(lambda at=at: executions(run_dir) >= at, f"{at} executions", process)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)
        kills += 1
        process = daemon("run", "--resume", str(run_dir))
        if at == 6:  # the learner alone, once it is up: the daemon must start another
            learner = the_learner_of(process)
            assert learner > 0  # never os.kill(0, ...): that is the whole process group
            with contextlib.suppress(ProcessLookupError):  # it may have ended by itself
                os.kill(learner, signal.SIGKILL)
    _, errors = process.communicate(timeout=WAIT_S)
    assert process.returncode == 0, errors[-2000:]
    report = check_run(run_dir)
    assert report.whole, report.problems
    assert report.evaluations == 14
    assert report.segments == 1 + kills
    assert report.unfinished <= kills
