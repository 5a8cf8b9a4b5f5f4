"""Wiring of a session on the simulated Qutee: world, driver, mocap, bus, algorithm, printing."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable
from typing import TextIO

import zenoh

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from replay.checkpoint import Checkpoint, CheckpointWriter
from replay.run_directory import RunDirectory
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.pose import Pose2D
from rfqd_rt.seeding import rng_for
from scheduler import messages as msg
from scheduler.bus import Bus
from scheduler.clock import run_simulated
from scheduler.progress import ProgressPrinter
from scheduler.recording import RunRecorder
from scheduler.session import EpisodeReport, Session, SessionSummary

__all__ = ["make_algorithm", "run_simulated_session"]


# What ``--log json`` prints: the events, not the 50-100 Hz streams.
_LOGGED = (msg.EpisodeMessage, msg.ArchiveMessage, msg.ModelMessage, msg.SafetyMessage)


def _log_line(out: TextIO, bus: Bus, message: msg.Message) -> None:
    out.write(msg.json_line(bus.key(message.topic), message.topic, message) + "\n")
    out.flush()


def make_algorithm(config: ExperimentConfig) -> RFQD:
    """The ask/tell object of ``run.variant``."""
    return RFQD(config)


def run_simulated_session(
    config: ExperimentConfig,
    *,
    out: TextIO | None = None,
    live: bool | None = None,
    on_episode: Callable[[EpisodeReport], None] | None = None,
    zenoh_session: zenoh.Session | None = None,
    on_start: Callable[[Session], None] = lambda session: None,
    on_end: Callable[[], None] = lambda: None,
    log_json: bool = False,
    run_dir: RunDirectory | None = None,
    resume: Checkpoint | None = None,
) -> SessionSummary:
    """Run one session of ``config`` on a fresh simulated world, printing to ``out``.

    With ``zenoh_session`` the bus reaches other processes (monitor, operator commands);
    without, it is in-process only. ``on_start(session)`` and ``on_end()`` run on the loop
    around the session (the daemon installs its signal handlers there). ``log_json`` prints
    the daemon's events (episode, archive, model, safety) to ``out`` as JSON lines instead
    of the human-readable progress. With ``run_dir`` the run is recorded there
    (:class:`scheduler.recording.RunRecorder`) and checkpointed after every execution
    (``recording.checkpoints``). With ``resume`` (read from ``run_dir``'s checkpoint) the
    run goes on as its next segment: the robot is placed where the checkpoint left it, the
    algorithm, buffer, numbering and run frame continue.
    """
    printer = ProgressPrinter(out, live=live) if out is not None and not log_json else None

    def episode(report: EpisodeReport) -> None:
        if printer:
            printer.episode(report)
        if on_episode:
            on_episode(report)

    segment = resume.progress.segment + 1 if resume is not None else 1
    start = resume.progress.last_world_pose if resume is not None else Pose2D(0.0, 0.0, 0.0)
    # A new segment is a new stretch of world: fresh mocap noise, not the first segment's again.
    mocap_stream = "mocap" if segment == 1 else f"mocap/segment-{segment}"
    writer = None
    if run_dir is not None and config.recording.checkpoints:
        writer = CheckpointWriter(
            run_dir.checkpoint_path, config, fsync=config.recording.checkpoint_fsync,
            resume_from=resume,
        )  # fmt: skip
    with QuteeSimulation(config.sim, start=start) as world:
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng_for(config.run.seed, mocap_stream))

        async def main() -> SessionSummary:
            loop = asyncio.get_running_loop()
            bus = Bus(config.run.name, session=zenoh_session, loop=loop)
            session = Session(
                config=config, robot=robot, mocap=mocap,
                algorithm=resume.algorithm if resume is not None else make_algorithm(config),
                buffer=resume.buffer if resume is not None else None,
                bus=bus, on_episode=episode,
                on_train=printer.trained if printer else lambda report: None,
                checkpoint=writer.write if writer is not None else None,
                resume=resume.progress if resume is not None else None, segment=segment,
            )  # fmt: skip
            recorder = None
            if run_dir is not None:
                recorder = RunRecorder(
                    run_dir, config, bus, clock=session.run_time_s, segment=segment
                )
                progress = resume.progress if resume is not None else None
                if progress is not None and progress.last_episode_json is not None:
                    assert progress.last_archive_json is not None
                    recorder.restore_episode(
                        progress.last_episode_json, progress.last_archive_json,
                        run_time_s=progress.run_time_s,
                    )  # fmt: skip
            if printer:
                bus.subscribe(msg.SafetyMessage, printer.safety, remote=False)
            if log_json and out is not None:
                for message_type in _LOGGED:
                    bus.subscribe(
                        message_type, functools.partial(_log_line, out, bus), remote=False
                    )
            on_start(session)
            try:
                return await session.run()
            finally:
                on_end()
                if recorder is not None:
                    recorder.close()
                bus.close()

        try:
            return run_simulated(main, world, speed=config.run.speed)
        finally:
            if printer:
                printer.close()
