"""The session's concurrent tasks on the simulated clock: watchdog, operator, heartbeat."""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

from drivers.interface import DriverError
from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt import messages as msg
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import parse_config
from rfqd_rt.controller import crouch_targets
from rfqd_rt.recovery import Mode
from scheduler.episode import StopReason
from scheduler.runtime.bus import Bus
from scheduler.runtime.clock import LoopClock, run_simulated
from scheduler.session import Session
from tests.helpers import FALLER, FLIPPER, JUMP, LoggedSession

CONTROL_PERIOD_S = 1.0 / 50.0


def test_leaving_the_exploration_zone_preempts_within_one_control_period() -> None:
    config = parse_config(
        "",
        [
            "run.variant=no-da", "run.seed=3", "run.evaluations=8",
            "zones.exploration_radius_m=0.06", "zones.recovery_radius_m=5.0", "zones.beta_m=0.0",
        ],
    )  # fmt: skip
    run = LoggedSession(config)
    preemptions = [m for m in run.of(msg.SafetyMessage) if m.event == "preemption"]
    exits = [m for m in run.of(msg.SafetyMessage) if m.event == "zone_exit"]
    # Every preemption comes with or after a zone exit (with, unless the robot started
    # right on the ring and its last published state was already outside).
    assert len(exits) >= len(preemptions)
    assert all(any(e.time_s <= p.time_s for e in exits) for p in preemptions)
    preempted = [r for r in run.reports if not r.completed]
    assert preemptions
    assert len(preempted) == len(preemptions)
    states = run.of(msg.StateMessage)
    for report, event in zip(preempted, preemptions, strict=True):
        assert report.mode is Mode.EXPLORE
        assert report.start.distance_from_origin_m() <= 0.06
        # The first state outside the zone during this execution raised it...
        first_out = next(
            s for s in states
            if report.trace.start_s <= s.published_s and s.distance_from_centre_m > 0.06
        )  # fmt: skip
        assert event.time_s == pytest.approx(first_out.published_s, abs=1e-9)
        # ... and the controller stopped there and then, not at the next control tick.
        assert report.preempt_latency_s == pytest.approx(0.0, abs=1e-9)
        assert report.trace.end_s == pytest.approx(first_out.published_s, abs=1e-9)
        assert report.verdict is None  # not judged
    # After a preemption the robot recovers rather than explores on (given an archive to
    # recover with: with none, it explores from where it is, unpreempted).
    after = [
        run.reports[r.index + 1]
        for r in preempted
        if r.index + 1 < len(run.reports)
        and r.metrics.size > 0
        and r.end.distance_from_origin_m() > 0.06
    ]
    assert after
    assert all(r.mode is Mode.RECOVER for r in after)
    episodes = run.of(msg.EpisodeMessage)
    assert [e.outcome for e in episodes] == [
        "completed" if r.completed else "preempted" for r in run.reports
    ]


class MocapThatDies:
    """Simulated mocap that stops sending at ``cutoff_s`` (a camera unplugged)."""

    def __init__(self, inner: SimulatedMocap, cutoff_s: float) -> None:
        self.inner = inner
        self.cutoff_s = cutoff_s

    malformed = 0

    async def frames(self):
        async for frame in self.inner.frames():
            if frame.receive_time_s >= self.cutoff_s:
                await asyncio.Event().wait()
            yield frame


def test_stale_mocap_stops_the_robot() -> None:
    config = parse_config("", ["run.variant=random", "run.evaluations=5"])
    run = LoggedSession(
        config,
        mocap_factory=lambda w: MocapThatDies(
            SimulatedMocap(w, config.mocap, np.random.default_rng(0)), cutoff_s=4.0
        ),
    )
    assert run.summary.stop_reason == StopReason.MOCAP_STALE
    (stop,) = [m for m in run.of(msg.SafetyMessage) if m.event == "stop"]
    # Freshness counts from the capture time of the last usable frame.
    last_frame = max(f.capture_time_s for f in run.of(msg.MocapMessage) if f.valid)
    stale = config.watchdog.mocap_stale_s
    assert last_frame + stale < stop.time_s <= last_frame + stale + CONTROL_PERIOD_S + 1e-9
    assert stop.cause.startswith("mocap stale")
    assert not run.reports[-1].completed
    # Nothing was commanded after the stop but the stand.
    assert max(c.time_s for c in run.of(msg.CommandMessage)) <= stop.time_s + CONTROL_PERIOD_S


def operator_script(*commands: tuple[float, str]):
    """An operator that sends ``(simulated time, command)`` pairs on the bus."""

    async def operator(bus: Bus) -> None:
        clock = LoopClock()
        for at_s, command in commands:
            await clock.sleep_until(at_s)
            bus.publish(msg.ControlMessage(command=command, sender="test"))

    return operator


def test_operator_pause_resume_stop() -> None:
    config = parse_config("", ["run.variant=random", "run.evaluations=50"])
    run = LoggedSession(
        config, operator=operator_script((3.0, "pause"), (9.0, "resume"), (20.0, "stop"))
    )
    assert run.summary.stop_reason == StopReason.OPERATOR
    first = run.reports[0]
    assert not first.completed  # paused mid-controller (started at 1 s, after standing)
    assert first.trace.end_s == pytest.approx(3.0, abs=CONTROL_PERIOD_S)
    commanded = [c.time_s for c in run.of(msg.CommandMessage)]
    assert not [t for t in commanded if 3.0 + CONTROL_PERIOD_S < t < 9.0]  # still while paused
    assert [t for t in commanded if t > 9.0]  # went on after resume
    assert max(commanded) <= 20.0 + CONTROL_PERIOD_S  # stopped at once
    modes = {round(s.time_s): s.mode for s in run.of(msg.StatusMessage)}
    assert modes[5] == "paused"
    assert modes[12] == "explore"
    assert run.summary.simulated_s == pytest.approx(20.0 + config.robot.stand_s, abs=0.1)


def test_halt_waits_for_an_operator_resume() -> None:
    config = parse_config(
        "",
        [
            "run.variant=random", "run.evaluations=50", "watchdog.on_safety_stop=halt",
            "zones.exploration_radius_m=0.005", "zones.recovery_radius_m=0.01", "zones.beta_m=0",
        ],
    )  # fmt: skip
    run = LoggedSession(config, operator=operator_script((30.0, "resume"), (40.0, "stop")))
    safety = [
        (m.event, round(m.time_s)) for m in run.of(msg.SafetyMessage) if m.event != "zone_exit"
    ]
    assert safety[0][0] == "stop"
    assert ("resume", 30) in safety
    # Resumed outside the ring: the watchdog stops it again at once.
    assert [e for e, t in safety if t >= 30 and e == "stop"]
    assert run.summary.stop_reason == StopReason.OPERATOR
    statuses = {round(s.time_s): s.mode for s in run.of(msg.StatusMessage)}
    assert statuses[20] == "halted"
    commanded = [c.time_s for c in run.of(msg.CommandMessage)]
    assert not [t for t in commanded if safety[0][1] + 1 < t < 30.0]


def test_heartbeat_every_status_period() -> None:
    config = parse_config("", ["run.variant=random", "run.evaluations=2"])
    run = LoggedSession(config)
    statuses = run.of(msg.StatusMessage)
    beats = [s for s in statuses if s.heartbeat > 0]
    times = np.diff([s.time_s for s in beats])
    np.testing.assert_allclose(times, config.watchdog.status_period_s, atol=1e-9)
    assert [s.heartbeat for s in beats] == list(range(1, len(beats) + 1))
    assert statuses[-1].evaluations == 2
    assert [a.evaluations for a in run.of(msg.ArchiveMessage)] == [1, 2]
    assert len(run.of(msg.TransitionsMessage)) == 2
    assert len(run.of(msg.JointsMessage)) == 2 * 250


class RobotThatFaults:
    """A simulated Qutee whose servo bus fails on the ``fail_at``-th command."""

    def __init__(self, inner: SimulatedQutee, fail_at: int) -> None:
        self.inner = inner
        self.fail_at = fail_at
        self.commands = 0
        self.stands = 0
        self.joint_limits_rad = inner.joint_limits_rad

    async def set_torque(self, enabled: bool) -> None:
        await self.inner.set_torque(enabled)

    async def send_joint_targets(self, targets_rad) -> None:
        self.commands += 1
        if self.commands == self.fail_at:
            raise DriverError("servo 23 did not answer 3 times")
        await self.inner.send_joint_targets(targets_rad)

    async def read_joint_state(self):
        return await self.inner.read_joint_state()

    async def stand(self) -> None:
        self.stands += 1
        await self.inner.stand()


def test_a_driver_fault_stops_the_robot_in_a_safe_pose() -> None:
    config = parse_config("", ["run.variant=random", "run.evaluations=5"])
    run = LoggedSession(config, robot_factory=lambda inner: RobotThatFaults(inner, fail_at=300))
    summary, robot, messages = run.summary, run.robot, run.of(msg.SafetyMessage)
    assert summary.stop_reason == StopReason.DRIVER_FAULT
    assert summary.evaluations == 1  # the second execution died at its 50th tick
    (fault,) = [m for m in messages if m.event != "zone_exit"]
    assert fault.event == "fault"
    assert fault.cause == "driver fault: servo 23 did not answer 3 times"
    assert robot.stands == 2  # at the start, and after the fault
    assert robot.commands == 300  # nothing was sent after the failure


def test_a_real_fall_stops_the_robot_and_ends_the_run() -> None:
    # Without the tipping rule (both tiers' horizons 0): the fall itself is tested here.
    config = parse_config(
        "",
        ["run.variant=random", "run.evaluations=3", "watchdog.tip_tiers=[]"],
    )  # fmt: skip
    truth: list[tuple[float, float]] = []

    class Falls(RFQD):
        def plan(self, context):  # type: ignore[no-untyped-def]
            plan = super().plan(context)
            return dataclasses.replace(plan, genotype=np.array(FLIPPER))

    bus = Bus(config.run.name)
    messages: list[msg.Message] = []
    for message_type in (msg.SafetyMessage, msg.StateMessage, msg.CommandMessage):
        bus.subscribe(message_type, messages.append, remote=False)
    with QuteeSimulation(config.sim) as world:
        session = Session(
            config=config, robot=SimulatedQutee(world, config.robot),
            mocap=SimulatedMocap(world, config.mocap, np.random.default_rng(0)),
            algorithm=Falls(config), bus=bus,
        )  # fmt: skip
        bus.subscribe(
            msg.StateMessage,
            lambda m: truth.append((m.published_s, world.tilt_rad())),
            remote=False,
        )
        summary = run_simulated(session.run, world)
        final_tilt = world.tilt_rad()
    assert summary.stop_reason == StopReason.FALL
    assert summary.evaluations == 0  # the falling execution was not judged
    (stop,) = [m for m in messages if isinstance(m, msg.SafetyMessage) and m.event == "stop"]
    assert stop.cause.startswith("fall: tilt")
    # It was a fall of the robot: the ground truth was past the limit when the watchdog
    # acted, and the estimate had not run ahead of the frames.
    fallen_at = next(t for t, tilt in truth if tilt > config.robot.fall_tilt_rad)
    assert fallen_at - 0.05 <= stop.time_s <= fallen_at + CONTROL_PERIOD_S
    states = [m for m in messages if isinstance(m, msg.StateMessage)]
    assert max(s.coasting_s for s in states) <= config.watchdog.max_coast_s
    # What it did next: nothing but the stand was commanded, and the run ended.
    after = [m for m in messages if isinstance(m, msg.CommandMessage) and m.time_s > stop.time_s]
    assert len(after) <= 1
    assert final_tilt > 1.0  # nobody rights a simulated robot


def test_a_controller_that_would_flip_the_robot_is_preempted_before_the_fall() -> None:
    config = parse_config(
        "",
        [
            "run.variant=random",
            "run.evaluations=3",
            "watchdog.tip_tiers=[[0.5, 0.25], [0.35, 0.1]]",
        ],
    )
    truth: list[float] = []

    discarded: list[np.ndarray] = []

    class Flips(RFQD):
        def plan(self, context):  # type: ignore[no-untyped-def]
            plan = super().plan(context)
            return dataclasses.replace(plan, genotype=np.array(FLIPPER))

        def discard(self, plan):  # type: ignore[no-untyped-def]
            discarded.append(plan.genotype)
            super().discard(plan)

    bus = Bus(config.run.name)
    safety: list[msg.SafetyMessage] = []
    statuses: list[msg.StatusMessage] = []
    bus.subscribe(msg.SafetyMessage, safety.append, remote=False)
    bus.subscribe(msg.StatusMessage, statuses.append, remote=False)
    with QuteeSimulation(config.sim) as world:
        session = Session(
            config=config, robot=SimulatedQutee(world, config.robot),
            mocap=SimulatedMocap(world, config.mocap, np.random.default_rng(0)),
            algorithm=Flips(config), bus=bus,
        )  # fmt: skip
        bus.subscribe(msg.StateMessage, lambda m: truth.append(world.tilt_rad()), remote=False)
        summary = run_simulated(session.run, world)
        final_tilt = world.tilt_rad()
    tipping = [m for m in safety if m.event == "preemption" and m.cause.startswith("tipping")]
    assert tipping  # the watchdog saw it coming...
    assert summary.stop_reason != StopReason.FALL  # ...and the robot never fell
    assert max(truth) < config.robot.fall_tilt_rad  # (the simulation's ground truth)
    assert final_tilt < 0.3  # it stood back on its feet after each
    assert 1 <= statuses[-1].tip_preemptions <= len(tipping)  # the last may follow it
    assert statuses[-1].falls == 0
    # Each tipping controller is discarded: never proposed again (else the BSP, with the
    # controller unjudged, picks it again and again: bench/reliability/soak.py saw 1,990 in a row).
    assert len(discarded) == len(tipping)
    assert summary.evaluations == 0


class _CommandLog(SimulatedQutee):
    """The simulated robot, logging (time, what) of every targets command and stand."""

    def __init__(self, world: QuteeSimulation, robot, log: list) -> None:  # type: ignore[no-untyped-def]
        super().__init__(world, robot)
        self.log = log

    async def send_joint_targets(self, targets_rad: np.ndarray) -> None:
        self.log.append((self.world.time_s, np.asarray(targets_rad).copy()))
        await super().send_joint_targets(targets_rad)

    async def stand(self) -> None:
        self.log.append((self.world.time_s, "stand"))
        await super().stand()


@pytest.mark.parametrize("crouch_s", [0.5, 0.0])
def test_after_a_tipping_preemption_the_robot_crouches_then_stands(crouch_s: float) -> None:
    """The controller a 2-hour run fell from, 0.2 s after the watchdog stopped it, standing at
    once (bench/diagnostics/tip_reaction.py): the crouch catches it."""
    config = parse_config(
        "", ["run.variant=random", "run.evaluations=1", f"watchdog.tip_crouch_s={crouch_s}", JUMP]
    )

    class FallsThenWalks(RFQD):
        plans = 0

        def plan(self, context):  # type: ignore[no-untyped-def]
            self.plans += 1
            gait = np.array(FALLER) if self.plans == 1 else np.full(24, 0.5)
            return dataclasses.replace(super().plan(context), genotype=gait)

    bus = Bus(config.run.name)
    safety: list[msg.SafetyMessage] = []
    bus.subscribe(msg.SafetyMessage, safety.append, remote=False)
    log: list = []
    walker = FallsThenWalks(config)
    with QuteeSimulation(config.sim) as world:
        session = Session(
            config=config, robot=_CommandLog(world, config.robot, log),
            mocap=SimulatedMocap(world, config.mocap, np.random.default_rng(0)),
            algorithm=walker, bus=bus,
        )  # fmt: skip
        summary = run_simulated(session.run, world)
    (tip, *_) = [m for m in safety if m.event == "preemption" and m.cause.startswith("tipping")]
    after = [(t, what) for t, what in log if t >= tip.time_s]
    crouch = crouch_targets(config.watchdog.tip_crouch_elbow_rad)
    crouched = [
        t for t, what in after if not isinstance(what, str) and np.array_equal(what, crouch)
    ]
    stands = [t for t, what in after if isinstance(what, str)]
    if crouch_s > 0:
        assert summary.stop_reason != StopReason.FALL
        assert crouched
        assert stands
        # It crouched at the watchdog's call, not at the next control tick, and stood
        # crouch_s later.
        assert crouched[0] == pytest.approx(tip.time_s, abs=1e-9)
        assert stands[0] - crouched[0] == pytest.approx(crouch_s, abs=1e-9)
    else:
        assert not crouched
        assert summary.stop_reason == StopReason.FALL  # standing at once: this one fell


def test_a_stop_between_two_ticks_ends_the_execution_at_once() -> None:
    """The crouch after a tipping stop must not wait for the next control tick: 8 ms of it
    let bench/diagnostics/tip_reaction.py's LATE_TIPPER fall (tests/bench/test_tip_reaction.py)."""
    from rfqd_rt.controller import PeriodicGaitController
    from scheduler.execution import execute_controller

    config = parse_config("", ["controller.execution_s=1.0"])
    controller = PeriodicGaitController(np.full(24, 0.5), config.controller)
    with QuteeSimulation(config.sim) as world:
        robot = SimulatedQutee(world, config.robot)

        async def main() -> tuple:
            await robot.stand()
            clock = LoopClock()
            stop = asyncio.Event()
            start_s = clock.now_s()

            async def stop_at(t_s: float) -> None:
                await clock.sleep_until(t_s)
                stop.set()

            stopper = asyncio.create_task(stop_at(start_s + 0.108))  # 0.1 + 0.008 s
            trace = await execute_controller(
                robot, controller, clock, control_hz=config.robot.control_hz,
                duration_s=config.controller.execution_s, stop=stop,
            )  # fmt: skip
            await stopper
            return start_s, trace

        start_s, trace = run_simulated(main, world)
    assert trace.completed is False
    assert trace.end_s - start_s == pytest.approx(0.108, abs=world.physics_dt_s + 1e-9)
    assert len(trace.tick_times_s) == 6  # the ticks at 0, 0.02, ..., 0.1 s; not the one at 0.12


@pytest.mark.parametrize("ramp_s", [0.3, 0.0])
def test_an_execution_ramps_in_from_where_the_joints_are(ramp_s: float) -> None:
    from rfqd_rt.controller import PeriodicGaitController
    from scheduler.execution import execute_controller

    config = parse_config("", [f"controller.ramp_s={ramp_s}", "controller.execution_s=1.0"])
    rng = np.random.default_rng(7)
    first, second = (PeriodicGaitController(rng.random(24), config.controller) for _ in "ab")
    ticks: list[tuple[float, np.ndarray, np.ndarray]] = []
    with QuteeSimulation(config.sim) as world:
        robot = SimulatedQutee(world, config.robot)

        async def main() -> None:
            await robot.stand()
            clock = LoopClock()
            for controller in (first, second):  # the second starts where the first left the legs
                ticks.clear()
                trace = await execute_controller(
                    robot, controller, clock, control_hz=config.robot.control_hz,
                    duration_s=config.controller.execution_s,
                    on_tick=lambda t, joints, target: ticks.append(
                        (t, joints.positions_rad.copy(), target.copy())),
                )  # fmt: skip

            start_s = trace.start_s
            _, joints0, target0 = ticks[0]
            if ramp_s > 0:
                np.testing.assert_allclose(target0, joints0)  # no jump: where the joints are
                assert np.abs(second.targets_at(0.0) - joints0).max() > 0.1  # the jump it avoids
            else:
                np.testing.assert_array_equal(target0, second.targets_at(0.0))
            for t, _, target in ticks:
                if t - start_s >= ramp_s:  # from ramp_s on, the gait's own
                    np.testing.assert_array_equal(target, second.targets_at(t - start_s))
            np.testing.assert_array_equal(trace.targets_rad[0], target0)  # what the trace keeps

        run_simulated(main, world)
