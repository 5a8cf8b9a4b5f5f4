"""``rfqd-rt run`` as a long-running process: the bus, the session and the signals.

The first SIGINT or SIGTERM aborts the current controller, stands the robot, flushes and
closes the bus, and the process exits 0 after its summary; a second signal exits at once
(status 130) without any of that, for when the first is not enough.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import signal
import sys
from pathlib import Path
from typing import TextIO

from replay.run_directory import RunDirectory
from rfqd_rt.algorithm import VARIANTS
from rfqd_rt.config import ExperimentConfig
from scheduler.episode import SessionSummary
from scheduler.foxglove.live import FoxgloveServer
from scheduler.resume import ResumePlan
from scheduler.runtime.bus import open_zenoh, with_concrete_ports
from scheduler.session import Session
from scheduler.session_wiring import SessionOptions
from scheduler.simulated_run import simulate

__all__ = ["SignalStop", "run_daemon"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class SignalStop:
    """Turns the first stop signal into a clean session stop, the second into an exit."""

    def __init__(self, out: TextIO) -> None:
        self._out = out
        self.received: list[str] = []

    def install(self, session: Session) -> None:
        loop = asyncio.get_running_loop()
        for signum in _SIGNALS:
            loop.add_signal_handler(signum, self._on_signal, session, signum)

    def uninstall(self) -> None:
        loop = asyncio.get_running_loop()
        for signum in _SIGNALS:
            loop.remove_signal_handler(signum)

    def _on_signal(self, session: Session, signum: int) -> None:
        name = signal.Signals(signum).name
        self.received.append(name)
        if len(self.received) == 1:
            print(f"\n{name}: stopping after standing the robot (again to exit at once)",
                  file=self._out, flush=True)  # fmt: skip
            session.request_stop(f"{name} received")
            return
        print(f"{name} again: exiting now", file=self._out, flush=True)
        os._exit(130)


def run_daemon(
    config: ExperimentConfig,
    *,
    out: TextIO = sys.stdout,
    log_json: bool = False,
    run_dir: Path | None = None,
    resume: ResumePlan | None = None,
) -> SessionSummary:
    """Run one session of ``config`` with its bus on zenoh, stopping cleanly on signals,
    recorded in ``run_dir`` (default: a new folder under ``recording.root``), or, with
    ``resume``, as the next segment of that plan's run."""
    signals = SignalStop(out)
    # First, so that a taken port fails the run before anything is created or recorded.
    foxglove = (
        FoxgloveServer.start(config.run.name, config.foxglove) if config.foxglove.enabled else None
    )
    try:
        return _run(config, out=out, log_json=log_json, run_dir=run_dir, resume=resume,
                    signals=signals, foxglove=foxglove)  # fmt: skip
    finally:
        if foxglove is not None:
            foxglove.close()


def _run(
    config: ExperimentConfig, *, out: TextIO, log_json: bool, run_dir: Path | None,
    resume: ResumePlan | None, signals: SignalStop, foxglove: FoxgloveServer | None,
) -> SessionSummary:  # fmt: skip
    if VARIANTS[config.run.variant].uses_model and config.learner.mode == "local":
        config = dataclasses.replace(config, bus=with_concrete_ports(config.bus))
    with open_zenoh(config.bus) as zenoh_session:
        if resume is not None:
            directory = resume.directory
        elif run_dir is not None:
            directory = RunDirectory.at(run_dir)
        else:
            directory = RunDirectory.create(
                Path(config.recording.root), variant=config.run.variant, seed=config.run.seed
            )
        options = SessionOptions(
            out=out, zenoh_session=zenoh_session, on_start=signals.install,
            on_end=signals.uninstall, log_json=log_json, run_dir=directory,
            resume=resume.checkpoint if resume is not None else None, foxglove=foxglove,
        )  # fmt: skip
        if not log_json:
            if resume is not None:
                p = resume.checkpoint.progress
                print(f"resuming {directory.path} at episode {p.episodes} "
                      f"({resume.checkpoint.algorithm.evaluations} evaluations, "
                      f"{p.run_time_s:.0f} s of run time), segment {options.segment}",
                      file=out, flush=True)  # fmt: skip
                for change in resume.changes:
                    print(f"resume: {change}", file=out, flush=True)
            else:
                print(f"run directory: {directory.path}", file=out, flush=True)
            if foxglove is not None:
                print(f"foxglove: live view on {foxglove.url} (Open connection -> Foxglove "
                      "WebSocket)", file=out, flush=True)  # fmt: skip
        if config.run.robot == "qutee":  # the servo and mocap drivers: only for the robot
            from scheduler.hardware_run import run_hardware_session as run
        else:
            run = simulate
        summary = run(config, options)
        with contextlib.suppress(OSError):  # a full disk: the experiment resumes the cell
            directory.write_stop({
            "stop_reason": summary.stop_reason, "evaluations": summary.evaluations,
            "preempted": summary.preempted, "simulated_s": summary.simulated_s,
            "segment": options.segment, "failure": summary.failure,
            })  # fmt: skip
        return summary
