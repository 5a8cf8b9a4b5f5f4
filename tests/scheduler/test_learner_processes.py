"""The learner as a process of its own on the bus: started by hand, killed, restarted.

Real processes on loopback (``python -m scheduler.cli``); the waits are on lines the
processes print, with generous bounds, never on a timing under test.
"""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from replay.run_directory import read_metrics
from tests.helpers import ROOT, SMALL_RUN_FLAGS, free_tcp_endpoint

WAIT_S = 240.0
SMALL = SMALL_RUN_FLAGS


class Process:
    """A ``rfqd-rt`` process whose output lines are read as they come."""

    def __init__(self, *args: str) -> None:
        self.popen = subprocess.Popen(
            [sys.executable, "-m", "scheduler.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_for(self, text: str, timeout_s: float = WAIT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.popen.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if text in line:
                return line
        pytest.fail(f"never saw {text!r}; output:\n" + "\n".join(self.seen[-40:]))

    def finish(self, timeout_s: float = WAIT_S) -> int:
        code = self.popen.wait(timeout=timeout_s)
        while not self.lines.empty():
            self.seen.append(self.lines.get())
        return code

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait()


@pytest.mark.slow
def test_a_daemon_survives_its_learner_and_adopts_the_next_one(tmp_path: Path) -> None:
    endpoint = free_tcp_endpoint()
    robot = "lab1"
    learner = Process("learner", "--name", robot, "--connect", endpoint)
    # No evaluation budget to race: the run goes on until the second learner has trained,
    # however long a loaded machine takes to start it, and is then stopped with SIGINT.
    daemon = Process(
        "run", "--speed", "4", "--evaluations", "10000", "--seed", "2",
        "--run-dir", str(tmp_path / "run"), "--set", f'bus.listen=["{endpoint}"]',
        "--set", f"run.name='{robot}'", "--set", "learner.mode='remote'", *SMALL,
    )  # fmt: skip
    second = None
    try:
        learner.wait_for("waiting for its daemon")
        ready = daemon.wait_for("learner ready")
        assert learner.popen.pid
        assert str(learner.popen.pid) in ready
        daemon.wait_for("model trained")
        daemon.wait_for("explore bsp")
        learner.popen.send_signal(signal.SIGKILL)
        learner.popen.wait()
        lost = daemon.wait_for("learner lost")
        assert "left the bus" in lost
        # The daemon goes on without it: executions continue, the status line says so.
        daemon.wait_for("learner lost", timeout_s=60.0)
        second = Process("learner", "--name", robot, "--connect", endpoint)
        back = daemon.wait_for("learner ready")
        assert str(second.popen.pid) in back
        daemon.wait_for("model trained")
        daemon.popen.send_signal(signal.SIGINT)
        assert daemon.finish() == 0
    finally:
        for p in (learner, daemon, second):
            if p is not None:
                p.kill()
    stopped = re.search(r"stopped after (\d+) evaluations(?: \(\+(\d+) preempted\))?",
                        daemon.seen[-1])  # fmt: skip
    assert stopped, daemon.seen[-5:]
    versions = [int(row["model_version"]) for row in read_metrics(tmp_path / "run" / "metrics.csv")]
    reasons = [row["reason"] for row in read_metrics(tmp_path / "run" / "metrics.csv")]
    assert len(versions) == int(stopped.group(1)) + int(stopped.group(2) or 0)  # rows: both
    assert versions == sorted(versions)
    assert versions[-1] >= 2
    # While it was gone the robot kept exploring with the last candidates the learner sent
    # (or by variation once they ran out), never stuck.
    lost_at = next(i for i, line in enumerate(daemon.seen) if "learner lost" in line)
    back_at = next(i for i, line in enumerate(daemon.seen) if "learner ready" in line
                   and i > lost_at)  # fmt: skip
    during = [line for line in daemon.seen[lost_at:back_at] if line.startswith("eval ")]
    assert during
    assert all("learner lost" in line for line in during)
    assert {"bsp: stale candidates", "no candidate: variation", "variation"} & {r for r in reasons}


def test_a_learner_refuses_keys_that_are_its_daemons() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "scheduler.cli", "learner", "--set", "zones.beta_m=0.2"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert "zones.beta_m" in line
    assert "model.device" in line


WARMED_THEN_BUILT = """
import sys
from scheduler.learner.node import _warm_torch
_warm_torch()
before = set(sys.modules)
import numpy as np
from replay.buffer import TransitionBuffer
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import parse_config
from scheduler.runtime.bus import Bus
from scheduler.learner.client import LearnerClient
from scheduler.learner.core import LearnerCore
from scheduler.protocol.payloads import pack_sync, unpack_sync
config = parse_config("", [])
client = LearnerClient(
    config=config, bus=Bus(config.run.name), algorithm=RFQD(config),
    buffer=TransitionBuffer(10), episodes=lambda: 1, reference_state=lambda: np.zeros(10),
)
LearnerCore(config, unpack_sync(pack_sync(client._sync_payload())), shared=False)
print(sorted(m for m in set(sys.modules) - before if m.split(".")[0] == "torch"))
"""


def test_a_learner_does_torchs_one_time_work_before_it_goes_up() -> None:
    # "Up" (the liveliness token) must mean ready to answer a sync: the first Adam imports
    # torch._dynamo (8.4 s on this machine beside a suite), which a first sync used to pay
    # and a daemon counted as a late learner.
    done = subprocess.run(
        [sys.executable, "-c", WARMED_THEN_BUILT], cwd=ROOT, capture_output=True, text=True,
        timeout=WAIT_S,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]"  # nothing of torch's left to load
