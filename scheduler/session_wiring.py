"""What every session needs around it, on any robot: bus, algorithm, printing, recording,
checkpoints and resume. :mod:`scheduler.simulated_run` and :mod:`scheduler.hardware_run`
supply the robot, the mocap and the event loop."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import TextIO

import zenoh

from drivers.interface import MocapSource, RobotDriver
from replay.checkpoint import Checkpoint, CheckpointWriter
from replay.run_directory import RunDirectory
from rfqd_rt import messages as msg
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import ExperimentConfig
from scheduler.episode import EpisodeReport, SessionSummary
from scheduler.foxglove.live import FoxgloveFeed, FoxgloveServer
from scheduler.foxglove.scene import scene_for
from scheduler.progress import ProgressPrinter
from scheduler.protocol import topics
from scheduler.recorder import RunRecorder
from scheduler.runtime.bus import Bus
from scheduler.session import Session

__all__ = ["SessionOptions", "make_algorithm", "session_main"]

# What ``--log json`` prints: the events, not the 50-100 Hz streams.
_LOGGED = (msg.EpisodeMessage, msg.ArchiveMessage, msg.ModelMessage, msg.SafetyMessage)


def _log_line(out: TextIO, bus: Bus, message: msg.Message) -> None:
    out.write(msg.json_line(bus.key(message.topic), message.topic, message) + "\n")
    out.flush()


def make_algorithm(config: ExperimentConfig) -> RFQD:
    """The ask/tell object of ``run.variant``."""
    return RFQD(config)


@dataclass(frozen=True)
class SessionOptions:
    """How a session is watched and recorded (see :func:`session_main`)."""

    out: TextIO | None = None
    live: bool | None = None
    on_episode: Callable[[EpisodeReport], None] | None = None
    zenoh_session: zenoh.Session | None = None
    on_start: Callable[[Session], None] = field(default=lambda session: None)
    on_end: Callable[[], None] = field(default=lambda: None)
    log_json: bool = False
    run_dir: RunDirectory | None = None
    resume: Checkpoint | None = None
    foxglove: FoxgloveServer | None = None  # a live view of everything the session publishes

    @property
    def segment(self) -> int:
        """This segment's number: after the checkpoint's, and after any segment that
        crashed before it could checkpoint."""
        if self.resume is None:
            return 1
        on_disk = self.run_dir.last_segment() if self.run_dir is not None else 0
        return max(self.resume.progress.segment, on_disk) + 1


def session_main(
    config: ExperimentConfig, robot: RobotDriver, mocap: MocapSource, options: SessionOptions
) -> tuple[Callable[[], Awaitable[SessionSummary]], Callable[[], None]]:
    """The session's coroutine function (to run on the robot's event loop) and a cleanup.

    With ``zenoh_session`` the bus reaches other processes (monitor, operator commands);
    without, it is in-process only. ``on_start(session)`` and ``on_end()`` run on the loop
    around the session (the daemon installs its signal handlers there). ``log_json`` prints
    the daemon's events (episode, archive, model, safety) to ``out`` as JSON lines instead
    of the human-readable progress. With ``run_dir`` the run is recorded there
    (:class:`scheduler.recorder.RunRecorder`) and checkpointed after every execution
    (``recording.checkpoints``); with ``resume`` (read from ``run_dir``'s checkpoint) it
    goes on as that run's next segment: algorithm, buffer, numbering and run frame continue.
    """
    o = options
    printer = ProgressPrinter(o.out, live=o.live) if o.out is not None and not o.log_json else None

    def episode(report: EpisodeReport) -> None:
        if printer:
            printer.episode(report)
        if o.on_episode:
            o.on_episode(report)

    writer = None
    if o.run_dir is not None and config.recording.checkpoints:
        writer = CheckpointWriter(
            o.run_dir.checkpoint_path, config, fsync=config.recording.checkpoint_fsync,
            resume_from=o.resume,
        )  # fmt: skip
    resume = o.resume

    async def main() -> SessionSummary:
        bus = Bus(
            config.run.name,
            session=o.zenoh_session,
            loop=asyncio.get_running_loop(),
            limits=config.bus,
        )
        session = Session(
            config=config, robot=robot, mocap=mocap,
            algorithm=resume.algorithm if resume is not None else make_algorithm(config),
            buffer=resume.buffer if resume is not None else None,
            bus=bus, on_episode=episode,
            on_train=printer.trained if printer else lambda report: None,
            on_learner=printer.learner if printer else lambda state, why: None,
            checkpoint=writer.write if writer is not None else None,
            resume=resume.progress if resume is not None else None, segment=o.segment,
        )  # fmt: skip
        recorder = _recorder(config, o, bus, session) if o.run_dir is not None else None
        # Announced on the bus while it runs: `rfqd-rt monitor --list` finds the robots there.
        presence = bus.declare_presence(topics.DAEMON_PRESENCE_TOPIC)
        feed = None
        if o.foxglove is not None:
            feed = FoxgloveFeed(o.foxglove, scene_for(config.run.name, config.foxglove))
            feed.attach(bus)
        _print_and_log(o, bus, session, printer)
        o.on_start(session)
        try:
            return await session.run()
        finally:
            o.on_end()
            if recorder is not None:
                recorder.close()
            if feed is not None:
                feed.close()
            presence.close()
            bus.close()

    def cleanup() -> None:
        if printer:
            printer.close()

    return main, cleanup


def _recorder(
    config: ExperimentConfig, o: SessionOptions, bus: Bus, session: Session
) -> RunRecorder:
    """The run's recorder; a resumed run's last episode re-recorded if a crash lost it."""
    assert o.run_dir is not None
    recorder = RunRecorder(
        o.run_dir, config, bus, clock=session.run_time_s, segment=o.segment,
        on_failure=session.fail,
    )  # fmt: skip
    progress = o.resume.progress if o.resume is not None else None
    if progress is not None and progress.last_episode_json is not None:
        assert progress.last_archive_json is not None
        recorder.restore_episode(
            progress.last_episode_json, progress.last_archive_json,
            run_time_s=progress.run_time_s,
        )  # fmt: skip
    return recorder


def _print_and_log(
    o: SessionOptions, bus: Bus, session: Session, printer: ProgressPrinter | None
) -> None:
    """Safety lines to the printer; with ``log_json`` the daemon's events as JSON lines."""
    if printer:
        printer.run_time_of = session.run_time_at
        bus.subscribe(msg.SafetyMessage, printer.safety, remote=False)
    if o.log_json and o.out is not None:
        for message_type in _LOGGED:
            bus.subscribe(message_type, functools.partial(_log_line, o.out, bus), remote=False)
