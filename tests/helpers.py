"""What the tests share that is not a fixture: small configurations, recorded controllers,
a free port, a bounded wait, the bench scripts as modules, and the project's folders.

Tests import these as ``from tests.helpers import ...``; ``conftest.py`` holds the fixtures
only (pytest discourages importing a conftest).
"""

from __future__ import annotations

import asyncio
import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from replay.buffer import TransitionBuffer
from rfqd_rt import messages as msg
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import ExperimentConfig, parse_config
from rfqd_rt.model import Transitions
from scheduler.episode import EpisodeReport
from scheduler.protocol import topics
from scheduler.runtime.bus import Bus
from scheduler.runtime.clock import run_simulated
from scheduler.session import Session

# The repository (config.toml, bench/, the packages) and the tests' own recorded data.
ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"


def collect_transitions(evaluations: int, seed: int) -> Transitions:
    """Transitions of ``evaluations`` random controllers on the simulated robot (no zones)."""
    config = parse_config(
        "",
        [
            "run.variant=random", f"run.seed={seed}", f"run.evaluations={evaluations}",
            "zones.exploration_radius_m=50", "zones.recovery_radius_m=100",
        ],
    )  # fmt: skip
    buffer = TransitionBuffer(10**6)
    with QuteeSimulation(config.sim) as world:
        run_simulated(
            Session(
                config=config,
                robot=SimulatedQutee(world, config.robot),
                mocap=SimulatedMocap(world, config.mocap, np.random.default_rng(seed)),
                algorithm=RFQD(config),
                buffer=buffer,
            ).run,
            world,
        )
    return buffer.transitions()


def free_tcp_endpoint() -> str:
    """A zenoh endpoint on a loopback port that is free right now."""
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


# CLI runs in tests listen on a port of their own, never the default 7447 a user's daemon
# (or a parallel test run) may hold.
ANY_PORT = ["--set", 'bus.listen=["tcp/127.0.0.1:0"]']


# RF-QD small enough to train and imagine within a few executions, zones too wide to leave.
SMALL_RFQD = [
    "run.variant=rfqd", "run.schedule=sequential", "run.speed=inf", "run.evaluations=6",
    "qd.initial_random=3", "model.retrain_every=2", "model.hidden_units=32",
    "model.max_epochs=3", "imagination.batch_size=32", "zones.exploration_radius_m=50",
    "zones.recovery_radius_m=100",
]  # fmt: skip


# The same for a whole `rfqd-rt run` process (the concurrent default, a learner process).
SMALL_RUN_FLAGS = [
    "--set", "model.hidden_units=32", "--set", "model.max_epochs=5",
    "--set", "imagination.batch_size=32", "--set", "qd.initial_random=3",
    "--set", "model.retrain_every=3", "--set", "zones.exploration_radius_m=50",
    "--set", "zones.recovery_radius_m=100",
]  # fmt: skip


# A controller that tips the simulated Qutee over from standing, about 2.6 s in (found by
# search among extreme random gaits: most never fall).
FLIPPER = [
    0.1153, 0.2544, 0.9748, 1.0, 1.0, 0.6172, 1.0, 0.2031, 0.9862, 1.0, 1.0, 0.4671, 1.0,
    0.3229, 0.0, 1.0, 0.7396, 0.4747, 0.9968, 0.3969, 1.0, 0.0051, 0.6868, 0.0,
]  # fmt: skip


# The controller the 2-hour concurrent RF-QD cell (compute scale 2.95, seed 0) fell from,
# 0.2 s after the watchdog stopped it for tipping (rounded to 4 decimals, as it still does).
FALLER = [
    0.974, 0.3719, 0.249, 0.9137, 0.1133, 0.8848, 0.4809, 0.8384, 0.7168, 0.96, 0.6754, 0.629,
    1.0, 0.0528, 0.6065, 0.9247, 0.9517, 0.4425, 0.9676, 0.4759, 0.5002, 0.9183, 0.5102, 0.5955,
]  # fmt: skip


# A controller a 2-hour concurrent RF-QD cell with the crouch (seed 1) stopped for tipping:
# replayed from standing it passes the fall limit crouching when caught with a 0.25 s
# horizon (1.10 rad), and peaks at 0.53 rad when caught with 0.4 s.
LATE_TIPPER = [
    0.9333, 0.5939, 0.8896, 0.9699, 0.9988, 0.4886, 1.0, 0.8271, 0.1698, 0.9679, 0.5662,
    0.4239, 0.6757, 0.0288, 0.536, 0.4626, 0.6438, 0.9553, 0.9938, 0.2577, 0.5475, 1.0,
    0.4601, 0.4561,
]  # fmt: skip


# The controller the 2-hour sequential RF-QD cell at compute scale 2.0 (seed 0) fell from,
# 2026-12-21: caught at 0.53 rad by the 0.5 rad tier, it passed the fall limit crouching.
# Replayed from standing it rises at up to 6-7 rad/s from 0.3 rad: the fast tier's case.
FAST_TIPPER = [
    1.0, 0.0427, 0.5957, 0.9645, 0.2723, 0.3063, 1.0, 0.2649, 0.2701, 0.997, 0.065, 0.4248,
    1.0, 0.8212, 0.9936, 0.9256, 0.6122, 0.5945, 0.9704, 1.0, 0.194, 0.9764, 0.8603, 0.19,
]  # fmt: skip


# The three above tip (and FALLER falls, LATE_TIPPER falls caught late) as recorded, jumping
# to their first targets: the watchdog tests that replay them say so, whatever the default
# of controller.ramp_s (ramped in, FALLER does not fall standing at once).
JUMP = "controller.ramp_s=0"


def small_rfqd_config(*extra: str):  # type: ignore[no-untyped-def]
    """:data:`SMALL_RFQD` with ``extra`` overrides."""
    return parse_config("", [*SMALL_RFQD, *extra])


def small_recorded_run(path: Path, evaluations: int, *extra: str) -> Path:
    """A short MAP-Elites run on the simulated robot in ``path``, recorded and
    checkpointed (a repertoire to navigate with, a recording to read)."""
    from replay.run_directory import RunDirectory
    from scheduler.simulated_run import run_simulated_session

    run = RunDirectory.at(path)
    config = small_rfqd_config("run.variant=map-elites", f"run.evaluations={evaluations}", *extra)
    run_simulated_session(config, run_dir=run)
    return run.path


def wait_until(condition, what: str, timeout_s: float, *, poll_s: float = 0.05) -> None:  # type: ignore[no-untyped-def]
    """Until ``condition()`` holds, failing the test after ``timeout_s`` naming ``what``:
    for tests of real processes on real sockets, the one place they wait on the wall clock."""
    import time

    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"not within {timeout_s} s: {what}")
        time.sleep(poll_s)


async def wait_until_async(condition, what: str, timeout_s: float = 60.0) -> None:  # type: ignore[no-untyped-def]
    """:func:`wait_until` on a running loop: other threads (zenoh's) make ``condition`` true."""
    import asyncio
    import time

    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"not within {timeout_s} s: {what}")
        await asyncio.sleep(0.02)


def bench_module(name: str) -> ModuleType:
    """The bench script ``bench/<kind>/<name>.py`` as a module (``bench.<kind>.<name>``)."""
    found = sorted((ROOT / "bench").glob(f"*/{name}.py"))
    assert len(found) == 1, f"bench script {name!r}: {found}"
    return importlib.import_module(f"bench.{found[0].parent.name}.{name}")


class LoggedSession:
    """One simulated session with every bus message logged, and an optional operator."""

    def __init__(
        self, config: ExperimentConfig, *, operator=None, mocap_factory=None, robot_factory=None
    ) -> None:
        self.messages: list[msg.Message] = []
        self.reports: list[EpisodeReport] = []
        bus = Bus(config.run.name)
        for message_type in topics.TOPICS.values():
            bus.subscribe(message_type, self.messages.append, remote=False)
        with QuteeSimulation(config.sim) as world:
            robot = SimulatedQutee(world, config.robot)
            if robot_factory is not None:
                robot = robot_factory(robot)
            self.robot = robot
            if mocap_factory is None:
                mocap = SimulatedMocap(world, config.mocap, np.random.default_rng(0))
            else:
                mocap = mocap_factory(world)
            session = Session(
                config=config, robot=robot, mocap=mocap, algorithm=RFQD(config), bus=bus,
                on_episode=self.reports.append,
            )  # fmt: skip

            async def main():
                task = asyncio.create_task(operator(bus)) if operator else None
                try:
                    return await session.run()
                finally:
                    if task:
                        task.cancel()

            self.summary = run_simulated(main, world)

    def of(self, message_type: type[msg.Message]) -> list:
        return [m for m in self.messages if isinstance(m, message_type)]
