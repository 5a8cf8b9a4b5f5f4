"""The daemon as a user runs it: separate processes on the bus, signals, operator commands.

These start real processes (``python -m scheduler.cli``) and wait for them with generous
bounds; none of them waits on the wall clock for a timing under test.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from replay.mcap_file import read_recording
from tests.helpers import ROOT, SMALL_RUN_FLAGS, free_tcp_endpoint

PROCESS_TIMEOUT_S = 300.0
SHORT_RFQD = [
    "--set", "model.hidden_units=32", "--set", "model.max_epochs=5",
    "--set", "imagination.batch_size=32", "--set", "imagination.batches_per_evaluation=2",
]  # fmt: skip


def rfqd_rt(*args: str, stdout=subprocess.PIPE) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "scheduler.cli", *args],
        cwd=ROOT,
        stdout=stdout,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def isolated(endpoint: str, tmp_path: Path) -> list[str]:
    """The daemon listens on ``endpoint`` and records under ``tmp_path``."""
    return ["--set", f'bus.listen=["{endpoint}"]', "--set", f"recording.root='{tmp_path}'"]


def wait_until_daemon_listens(endpoint: str, daemon: subprocess.Popen) -> None:
    """Until ``rfqd-rt continue`` (harmless on a running daemon) finds it."""
    deadline = time.monotonic() + PROCESS_TIMEOUT_S
    while time.monotonic() < deadline:
        assert daemon.poll() is None, daemon.communicate()
        probe = subprocess.run(
            [sys.executable, "-m", "scheduler.cli", "continue", "--connect", endpoint],
            cwd=ROOT, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S,
        )  # fmt: skip
        if probe.returncode == 0:
            return
    pytest.fail("the daemon never listened")


@pytest.mark.slow
def test_a_monitor_process_sees_a_run_of_15_evaluations(tmp_path: Path) -> None:
    endpoint = free_tcp_endpoint()
    # A file, not a pipe: nobody reads a pipe while the run goes on, and a full one would
    # block the monitor.
    monitor_out = (tmp_path / "monitor.jsonl").open("w")
    monitor = rfqd_rt("monitor", "--json", "--connect", endpoint, stdout=monitor_out)
    try:
        daemon = rfqd_rt(
            "run", "--speed", "max", "--evaluations", "15", "--seed", "1",
            *isolated(endpoint, tmp_path), *SMALL_RUN_FLAGS,
        )  # fmt: skip
        try:
            out, err = daemon.communicate(timeout=PROCESS_TIMEOUT_S)
        finally:
            daemon.kill()
        assert daemon.returncode == 0, err
        assert "stopped after 15 evaluations" in out
    finally:
        monitor.send_signal(signal.SIGTERM)
        try:
            _, monitor_err = monitor.communicate(timeout=60)
        finally:
            monitor.kill()  # a monitor that ignored SIGTERM fails the test, never outlives it
            monitor_out.close()
    assert monitor.returncode == 0, monitor_err
    lines = (tmp_path / "monitor.jsonl").read_text().splitlines()
    received = [json.loads(line) for line in lines]
    topics = {r["topic"] for r in received}
    assert {"episode", "archive", "state", "status", "mocap", "joints", "command"} <= topics
    assert all(r["key"] == f"rfqd/qutee/{r['topic']}" for r in received)
    episodes = [r["message"] for r in received if r["topic"] == "episode"]
    # Episodes are never dropped: from the first one the monitor saw (it may connect a
    # moment after the daemon starts) to the last, none is missing.
    indices = [e["index"] for e in episodes]
    assert indices == list(range(indices[0], indices[-1] + 1))
    assert indices[0] <= 10  # the monitor started first; it may connect a few episodes late
    completed = [e for e in episodes if e["outcome"] == "completed"]
    assert len(completed) >= 15 - indices[0]
    archive = [r["message"] for r in received if r["topic"] == "archive"]
    assert archive[-1]["evaluations"] == 15
    assert archive[-1]["size"] >= 5
    # The learner's compute is charged on the simulated clock: the retrainings after 3, 6, 9
    # and 12 evaluations land at their modelled times whatever the machine, and the monitor
    # hears of them on /model and /status alike.
    models = [r["message"] for r in received if r["topic"] == "model"]
    statuses = [r["message"] for r in received if r["topic"] == "status"]
    assert models
    assert max(s["model_version"] for s in statuses) == max(m["version"] for m in models)


def test_sigterm_stands_the_robot_and_exits_cleanly(tmp_path: Path) -> None:
    endpoint = free_tcp_endpoint()
    daemon = rfqd_rt("run", "--speed", "1", "--variant", "random", *isolated(endpoint, tmp_path))
    try:
        wait_until_daemon_listens(endpoint, daemon)
        daemon.send_signal(signal.SIGTERM)
        out, err = daemon.communicate(timeout=60)
    finally:
        daemon.kill()
    assert daemon.returncode == 0, err
    assert "SIGTERM: stopping after standing the robot" in out
    assert "SIGTERM received" in out.splitlines()[-1]
    # The recording was finished properly, not left torn.
    (run_dir,) = tmp_path.iterdir()
    assert read_recording(run_dir / "run.mcap").complete


def test_operator_commands_reach_the_daemon(tmp_path: Path) -> None:
    endpoint = free_tcp_endpoint()
    daemon = rfqd_rt("run", "--speed", "1", "--variant", "random", *isolated(endpoint, tmp_path))
    try:
        wait_until_daemon_listens(endpoint, daemon)
        for command in ("pause", "stop"):
            sent = subprocess.run(
                [sys.executable, "-m", "scheduler.cli", command, "--connect", endpoint],
                cwd=ROOT, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S,
            )  # fmt: skip
            assert sent.returncode == 0, sent.stderr
            assert sent.stdout.strip() == f"sent {command} to robot qutee"
        out, err = daemon.communicate(timeout=60)
    finally:
        daemon.kill()
    assert daemon.returncode == 0, err
    assert "stopped by the operator" in out.splitlines()[-1]


def test_a_command_without_a_daemon_is_a_clear_error() -> None:
    endpoint = free_tcp_endpoint()
    sent = subprocess.run(
        [sys.executable, "-m", "scheduler.cli", "pause", "--connect", endpoint],
        cwd=ROOT, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S,
    )  # fmt: skip
    assert sent.returncode == 2
    assert sent.stderr.strip() == (
        f"rfqd-rt: error: no rfqd-rt daemon for robot 'qutee' at {endpoint}: is it running? "
        "(--connect ENDPOINT, --name NAME)"
    )


def _episodes_in(run_dir: Path) -> list[int]:
    from replay.run_directory import RunDirectory

    indices = []
    for segment in RunDirectory(run_dir).segments():
        for m in read_recording(segment).messages:
            if m.key.endswith("/episode"):
                indices.append(json.loads(m.data)["index"])
    return indices


@pytest.mark.slow
@pytest.mark.parametrize("schedule", ["sequential", "concurrent"])
def test_resume_after_sigkill_mid_execution_loses_only_the_execution_in_flight(
    tmp_path: Path, schedule: str
) -> None:
    import threading

    import zenoh

    from replay.run_directory import read_metrics
    from rfqd_rt.config import BusConfig
    from scheduler.runtime.bus import open_zenoh
    from scheduler.tools.monitor import client_bus_config

    endpoint = free_tcp_endpoint()
    run_dir = tmp_path / "run"
    # Retraining after evaluations 3, 6, 9...: the checkpoint after episode 6 holds a model
    # that is not due for retraining yet, so the resumed run's first selection uses it.
    small = [*SHORT_RFQD, "--set", "qd.initial_random=3", "--set", "model.retrain_every=3",
             "--set", "model.max_epochs=5"]  # fmt: skip
    daemon = rfqd_rt(
        "run", "--speed", "max", "--schedule", schedule, "--evaluations", "40",
        "--run-dir", str(run_dir), *small, *isolated(endpoint, tmp_path), stdout=subprocess.DEVNULL,
    )  # fmt: skip
    kill_at = 7  # SIGKILL at the first command of episode 7: that execution is in flight
    killed = threading.Event()

    def on_command(sample: zenoh.Sample) -> None:
        if json.loads(sample.payload.to_bytes())["episode"] >= kill_at and not killed.is_set():
            daemon.send_signal(signal.SIGKILL)
            killed.set()

    try:
        with open_zenoh(client_bus_config(BusConfig(), [endpoint])) as session:
            subscriber = session.declare_subscriber("rfqd/qutee/command", on_command)
            assert killed.wait(PROCESS_TIMEOUT_S), daemon.communicate()
            subscriber.undeclare()
        daemon.wait(timeout=60)
    finally:
        daemon.kill()
    assert daemon.returncode == -signal.SIGKILL
    rows = read_metrics(run_dir / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == list(range(kill_at))  # none of episode 7
    # The model the resume must start from (the checkpoint keeps only its newest).
    (kept,) = (run_dir / "checkpoint").glob("model-v*.safetensors")
    saved_model = tmp_path / kept.name
    saved_model.write_bytes(kept.read_bytes())

    resumed = rfqd_rt(
        "run", "--resume", str(run_dir), "--evaluations", str(kill_at + 3),
        "--set", f'bus.listen=["{free_tcp_endpoint()}"]',
    )  # fmt: skip
    out, err = resumed.communicate(timeout=PROCESS_TIMEOUT_S)
    assert resumed.returncode == 0, err
    assert f"resuming {run_dir} at episode {kill_at}" in out
    assert f"resume: run.evaluations = {kill_at + 3} (recorded: 40)" in out
    rows = read_metrics(run_dir / "metrics.csv")
    episodes = [int(r["episode"]) for r in rows]
    assert episodes == list(range(len(episodes)))
    assert len(episodes) >= kill_at + 3
    evaluations = [int(r["evaluations"]) for r in rows]
    assert evaluations == sorted(evaluations)
    assert evaluations[-1] == kill_at + 3
    recorded = _episodes_in(run_dir)  # both segments: every episode once at most
    assert len(recorded) == len(set(recorded))
    assert set(recorded) <= set(episodes)
    assert max(recorded) == episodes[-1]
    assert_the_model_survived(run_dir, saved_model)


def assert_the_model_survived(run_dir: Path, saved_model: Path) -> None:
    """The resumed learner started from the checkpoint's model: its sync names that version,
    its first selection came before any other model, and its next model follows it."""
    from replay.run_directory import RunDirectory

    directory = RunDirectory(run_dir)
    second = [
        (m.key.rsplit("/", 2)[-2:], json.loads(m.data))
        for m in read_recording(directory.segment_path(2)).messages
    ]
    results = [d["result"] for key, d in second if key == ["learner", "result"]]
    (sync,) = [r for r in results if r["kind"] == "sync"]
    assert saved_model.name == f"model-v{sync['model_version']}.safetensors"
    assert sync["model_version"] >= 1
    kinds = [d["job"]["kind"] for key, d in second if key == ["learner", "job"]]
    first_select = min(kinds.index(k) for k in ("select", "shortlist") if k in kinds)
    assert "adopt" not in kinds[:first_select]  # it selected with the checkpoint's model
    trained = [r["version"] for r in results if r["kind"] == "train"]
    assert not trained or trained[0] == sync["model_version"] + 1


def test_a_full_disk_during_a_checkpoint_is_one_line_and_the_previous_one_resumes(
    tmp_path: Path,
) -> None:
    """The child's files may not grow past 1 MB (RLIMIT_FSIZE, as a full disk does to a
    write): the first model's file (about 15 MB) cannot be written."""
    import resource

    def small_disk() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a refused write, not a killed process
        resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))

    run_dir = tmp_path / "run"
    wide = ["--set", "zones.exploration_radius_m=50", "--set", "zones.recovery_radius_m=100",
            "--set", "recording.mcap=false", "--set", "qd.initial_random=3"]  # fmt: skip
    result = subprocess.run(
        [sys.executable, "-m", "scheduler.cli", "run", "--speed", "max", "--evaluations", "8",
         "--run-dir", str(run_dir), "--set", f'bus.listen=["{free_tcp_endpoint()}"]', *wide],
        cwd=ROOT, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S,
        preexec_fn=small_disk,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.strip().splitlines()[-1:]
    assert line.startswith("rfqd-rt: error: checkpoint: cannot write model-v1.safetensors")
    assert "the previous checkpoint is kept" in line
    assert "Traceback" not in result.stderr
    assert not list((run_dir / "checkpoint").glob("*.tmp"))
    # The previous checkpoint (after the third execution, before the first model) resumes.
    resumed = rfqd_rt(
        "run", "--resume", str(run_dir), "--evaluations", "4",
        "--set", f'bus.listen=["{free_tcp_endpoint()}"]',
    )  # fmt: skip
    out, err = resumed.communicate(timeout=PROCESS_TIMEOUT_S)
    assert resumed.returncode == 0, err
    assert f"resuming {run_dir} at episode 3" in out
    assert "stopped after 4 evaluations" in out
