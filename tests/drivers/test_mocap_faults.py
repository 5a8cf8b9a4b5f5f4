"""Mocap faults beyond dropouts, in a session on the simulated clock: a frozen stream, a
body that teleports and stays, a source clock that jumps back, outlier streaks."""

from __future__ import annotations

import dataclasses

import numpy as np

from drivers.interface import MocapFrame
from drivers.sim_mocap import SimulatedMocap
from rfqd_rt import messages as msg
from rfqd_rt.config import parse_config
from scheduler.episode import StopReason
from tests.helpers import LoggedSession

RANDOM = ["run.variant=random", "run.evaluations=4"]


class Faulty:
    """Simulated mocap whose frames ``change(frame)`` alters from ``from_s`` on."""

    def __init__(self, inner: SimulatedMocap, from_s: float, change) -> None:  # type: ignore[no-untyped-def]
        self._inner, self._from_s, self._change = inner, from_s, change

    malformed = 0

    async def frames(self):  # type: ignore[no-untyped-def]
        async for frame in self._inner.frames():
            yield self._change(frame) if frame.receive_time_s >= self._from_s else frame


def session(change, from_s: float = 7.0, *extra: str) -> LoggedSession:  # type: ignore[no-untyped-def]
    config = parse_config("", [*RANDOM, *extra])
    return LoggedSession(
        config,
        mocap_factory=lambda w: Faulty(
            SimulatedMocap(w, config.mocap, np.random.default_rng(0)), from_s, change
        ),
    )


def test_a_frozen_stream_stops_the_robot_as_stale_and_says_why() -> None:
    frozen: list[MocapFrame] = []

    def repeat(frame: MocapFrame) -> MocapFrame:
        if not frozen:
            frozen.append(frame)
        # The same frame again and again, its capture stamp too (a stuck sender).
        return dataclasses.replace(frozen[0], receive_time_s=frame.receive_time_s)

    run = session(repeat)
    assert run.summary.stop_reason == StopReason.MOCAP_STALE
    (stop,) = [m for m in run.of(msg.SafetyMessage) if m.event == "stop"]
    assert "repeats the same frame" in stop.cause
    assert 7.5 <= stop.time_s <= 7.6


def test_a_teleport_that_stays_stops_the_robot() -> None:
    def teleport(frame: MocapFrame) -> MocapFrame:
        x, y, z = frame.position_m
        return dataclasses.replace(frame, position_m=(x + 1.0, y, z))

    run = session(teleport, 7.0, "zones.exploration_radius_m=5", "zones.recovery_radius_m=6")
    assert run.summary.stop_reason == StopReason.TRACKING_JUMP
    (stop,) = [m for m in run.of(msg.SafetyMessage) if m.event == "stop"]
    assert "jumped 1.0" in stop.cause
    states = run.of(msg.StateMessage)
    # Until the estimator gave up on the old pose it held it (the frames were outliers), and
    # the watchdog stopped at the restart, not at a zone.
    jumped = [s for s in states if s.jump_m > 0]
    assert jumped
    assert stop.time_s == jumped[0].published_s


def test_a_source_clock_that_jumps_back_is_not_believed_and_the_run_goes_on() -> None:
    def back(frame: MocapFrame) -> MocapFrame:
        return dataclasses.replace(frame, capture_time_s=frame.capture_time_s - 100.0)

    run = session(back)
    assert run.summary.stop_reason == StopReason.EVALUATIONS
    assert run.summary.evaluations == 4
    states = [s for s in run.of(msg.StateMessage) if s.published_s > 7.5]
    assert all(abs(s.published_s - s.time_s) < 0.05 for s in states)  # arrival times stood in


def test_a_streak_of_outliers_is_held_back_on_not_acted_on() -> None:
    # Eight frames in a row 15 cm off (a reflection): rejected; the estimate coasts 80 ms,
    # too long to act on, not long enough to call the mocap stale.
    def reflection(frame: MocapFrame) -> MocapFrame:
        if frame.capture_time_s <= 7.065:
            x, y, z = frame.position_m
            return dataclasses.replace(frame, position_m=(x + 0.15, y, z))
        return frame

    run = session(reflection)
    assert run.summary.stop_reason == StopReason.EVALUATIONS
    held = [m for m in run.of(msg.SafetyMessage) if m.event == "hold"]
    assert len(held) == 1
    assert "past its last accepted frame" in held[0].cause
    assert {s.frame for s in run.of(msg.StateMessage) if 6.99 <= s.time_s <= 7.065} == {"outlier"}
