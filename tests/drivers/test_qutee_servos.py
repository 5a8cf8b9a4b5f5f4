"""drivers.dynamixel_bus and drivers.qutee_servos on the simulated servo bus (a pty)."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, GroupSyncRead, PacketHandler, PortHandler

from drivers.dynamixel_bus import DynamixelBus, ServoBusError, ServoStatusError
from drivers.interface import DriverError, MocapFrame
from drivers.qutee_servos import QuteeServos, ServoStartupError, angles_to_ticks, ticks_to_angles
from drivers.simulated_servo_bus import XL330, Fault, SimulatedServoBus
from rfqd_rt.config import QUTEE_SERVO_IDS, parse_config
from tests.helpers import wait_until

IDS = list(QUTEE_SERVO_IDS)
SIGNS = [1, -1, 1] * 4
OFFSETS = [0.0, 0.1, -0.2] * 4


# A generous reply timeout: on a loaded machine the simulated servos (a Python thread) can
# be slow to answer, and only the faults a test injects may fail a transaction.
def servo_config(port: str, *extra: str):  # type: ignore[no-untyped-def]
    return parse_config(
        "", [f"servos.port='{port}'", f"servos.signs={SIGNS}", f"servos.offsets_rad={OFFSETS}",
             "servos.timeout_ms=250", "robot.stand_s=0.5", *extra],
    )  # fmt: skip


@pytest.fixture
def sim_bus():  # type: ignore[no-untyped-def]
    with SimulatedServoBus(IDS) as bus:
        yield bus


def open_servos(sim: SimulatedServoBus, *extra: str) -> QuteeServos:
    config = servo_config(sim.port, *extra)
    servos = config.servos
    bus = DynamixelBus.open(
        sim.port, servos.baudrate, timeout_s=servos.timeout_ms / 1e3, retries=servos.retries
    )
    return QuteeServos(bus, config.servos, config.robot)


def _sdk(call, port):  # type: ignore[no-untyped-def]
    """``call()`` retried on the SDK's own reply timeout (about 34 ms, no retries of its
    own), which a loaded machine's simulated servos can miss; any other result is final."""
    for _ in range(5):
        result = call()
        code = result[1] if isinstance(result, tuple) else result
        if code != COMM_RX_TIMEOUT:
            return result
        time.sleep(0.05)  # let the late answer land before the SDK drops it
        port.clearPort()
    return result


def test_the_sdk_pings_and_reads_the_simulated_bus(sim_bus: SimulatedServoBus) -> None:
    port = PortHandler(sim_bus.port)
    assert port.openPort()
    try:
        handler = PacketHandler(2.0)
        assert _sdk(lambda: handler.ping(port, 11), port) == (XL330.MODEL, 0, 0)
        read = _sdk(lambda: handler.read4ByteTxRx(port, 42, XL330.PRESENT_POSITION), port)
        assert read == (2048, 0, 0)
        for fast in (False, True):
            group = GroupSyncRead(port, handler, XL330.PRESENT_VELOCITY, 8)
            for servo_id in IDS:
                group.addParam(servo_id)
            assert _sdk(group.fastSyncRead if fast else group.txRxPacket, port) == 0
            assert group.getData(43, XL330.PRESENT_POSITION, 4) == 2048
    finally:
        port.closePort()


def test_angles_and_ticks_convert_both_ways_with_signs_and_offsets() -> None:
    config = servo_config("/dev/null").servos
    angles = np.linspace(-0.7, 0.7, 12)
    ticks = angles_to_ticks(angles, config)
    assert ticks[0] == round(2048 + (angles[0] - 0.0) * 4096 / (2 * math.pi))
    assert ticks[1] == round(2048 - (angles[1] - 0.1) * 4096 / (2 * math.pi))
    np.testing.assert_allclose(ticks_to_angles(ticks, config), angles, atol=2 * math.pi / 4096)


def test_a_full_control_tick_of_12_servos(sim_bus: SimulatedServoBus) -> None:
    async def main() -> None:
        servos = open_servos(sim_bus)
        report = await servos.start()
        assert set(report.models.values()) == {1200}
        await servos.set_torque(True)
        targets = np.linspace(-0.5, 0.5, 12)
        await servos.send_joint_targets(targets)  # one sync write
        state = await servos.read_joint_state()  # one fast sync read
        np.testing.assert_allclose(state.positions_rad, targets, atol=2 * math.pi / 4096)
        expected = angles_to_ticks(targets, servos.config)
        assert [sim_bus.position_ticks(i) for i in IDS] == list(expected)
        assert all(sim_bus.torque(i) for i in IDS)
        await servos.close()
        sim_bus.wait_until_idle()

    asyncio.run(main())
    assert not any(sim_bus.torque(i) for i in IDS)  # torque off on shutdown


def test_targets_beyond_the_limits_are_clamped_and_counted(sim_bus: SimulatedServoBus) -> None:
    async def main() -> None:
        servos = open_servos(sim_bus)
        await servos.set_torque(True)
        targets = np.zeros(12)
        targets[0], targets[4] = 3.0, -2.0  # beyond +pi/2 and -pi/4
        await servos.send_joint_targets(targets)
        state = await servos.read_joint_state()
        assert state.positions_rad[0] == pytest.approx(1.5708, abs=2e-3)
        assert state.positions_rad[4] == pytest.approx(-0.7854, abs=2e-3)
        assert servos.clamped_targets == 2
        with pytest.raises(ValueError, match="12 finite angles"):
            await servos.send_joint_targets(np.full(12, np.nan))
        await servos.close()

    asyncio.run(main())


@pytest.mark.parametrize("fault", [Fault.NO_ANSWER, Fault.BAD_CRC, Fault.SLOW])
def test_a_transient_fault_is_retried(sim_bus: SimulatedServoBus, fault: Fault) -> None:
    # The slow answer is held until the retry arrives: it lands in the retry, never in
    # the first attempt, however loaded the machine.
    bus = DynamixelBus.open(sim_bus.port, 3_000_000, timeout_s=0.2, retries=2)
    sim_bus.inject(22, fault, times=1, delay_s=None)
    data = bus.sync_read(XL330.PRESENT_VELOCITY, 8, IDS)
    assert len(data) == 12
    assert bus.stats.retries >= 1
    bus.close()


NAMED_22 = r"after 3 attempts\); servo 22 does not answer a ping$"
# A slow servo that never answers holds the line: no servo answers a ping, the bus is blamed.
SLOW_HOLDS_THE_LINE = r"after 3 attempts\); 12 of 12 servos do not answer a ping: the bus"


@pytest.mark.parametrize(
    ("fault", "message"),
    # A silent servo 22: the fast reply is cut short at it (and all after it); in a plain
    # sync read servo 23 answers where 22 should have; a corrupted answer is 22's. Each is
    # named. A slow servo holds every answer back on this bus: then nobody can be named.
    [
        (Fault.NO_ANSWER, r"(cut short|expected servo 22).*" + NAMED_22),
        (Fault.BAD_CRC, r"bad CRC.*" + NAMED_22),
        (Fault.SLOW, SLOW_HOLDS_THE_LINE),
    ],
)  # fmt: skip
@pytest.mark.parametrize("fast", [True, False])
def test_a_lasting_fault_becomes_a_driver_fault_after_the_retries(
    sim_bus: SimulatedServoBus, fault: Fault, message: str, fast: bool
) -> None:
    # 200 ms per attempt: ten times what a loaded machine's servos need to answer; a slow
    # answer held until the bus closes, so that no retry is satisfied by it.
    bus = DynamixelBus.open(sim_bus.port, 3_000_000, timeout_s=0.2, retries=2)
    sim_bus.inject(22, fault, delay_s=math.inf)
    with pytest.raises(ServoBusError, match=message) as raised:
        bus.sync_read(XL330.PRESENT_VELOCITY, 8, IDS, fast=fast)
    if fault is not Fault.SLOW:
        assert raised.value.servo_ids == (22,)
    assert bus.stats.failures == 1
    assert bus.stats.retries == 2
    bus.close()


def test_closing_mid_slow_answer_stops_the_servos_before_the_pty_closes() -> None:
    # A thread outliving close() wrote its late answers into the next test's pty (the fd
    # numbers are reused): a servo made silent there seemed to answer its ping.
    with SimulatedServoBus(IDS) as sim:
        sim.inject(11, Fault.SLOW, delay_s=600.0)
        bus = DynamixelBus.open(sim.port, 3_000_000, timeout_s=0.01, retries=0)
        assert not bus.answers_ping(11)
        wait_until(lambda: sim.instructions == 1, "the simulated servo to take the ping", 10.0)
        bus.close()
    assert not sim.serving


def test_two_silent_servos_are_both_named(sim_bus: SimulatedServoBus) -> None:
    bus = DynamixelBus.open(sim_bus.port, 3_000_000, timeout_s=0.2, retries=2)
    sim_bus.inject(21, Fault.NO_ANSWER)
    sim_bus.inject(32, Fault.NO_ANSWER)
    with pytest.raises(ServoBusError, match=r"servos 21, 32 do not answer a ping$") as raised:
        bus.sync_read(XL330.PRESENT_VELOCITY, 8, IDS)
    assert raised.value.servo_ids == (21, 32)
    bus.close()


def test_an_error_bit_is_reported_at_once_naming_the_servo(sim_bus: SimulatedServoBus) -> None:
    bus = DynamixelBus.open(sim_bus.port, 3_000_000, timeout_s=0.2, retries=2)
    sim_bus.inject(31, Fault.ERROR_BIT, error=0x04)
    with pytest.raises(ServoStatusError, match="servo 31: data range error"):
        bus.read(31, XL330.PRESENT_POSITION, 4)
    assert isinstance(ServoStatusError(31, 4), DriverError)
    bus.close()


def test_startup_refuses_missing_ids() -> None:
    with SimulatedServoBus(IDS[:9]) as sim:
        servos = open_servos(sim, "servos.retries=0")
        with pytest.raises(ServoStartupError, match=r"servos \[41, 42, 43\] did not answer"):
            asyncio.run(servos.start())


def test_startup_refuses_wrong_models() -> None:
    with SimulatedServoBus(IDS, model_number=1060) as sim:
        servos = open_servos(sim)
        with pytest.raises(
            ServoStartupError, match=r"wrong servo models \(all 12 servos report model 1060\)"
        ):
            asyncio.run(servos.start())


def test_startup_names_each_wrong_model_when_they_differ() -> None:
    with SimulatedServoBus(IDS, models={22: 1060, 41: 1190}) as sim:
        servos = open_servos(sim)
        with pytest.raises(
            ServoStartupError, match=r"wrong servo models \(id 22: 1060, id 41: 1190\)"
        ):
            asyncio.run(servos.start())


def test_startup_refuses_hardware_errors(sim_bus: SimulatedServoBus) -> None:
    sim_bus.set_hardware_error(22, 0x20)
    sim_bus.set_hardware_error(33, 0x04 | 0x01)
    servos = open_servos(sim_bus)
    with pytest.raises(
        ServoStartupError,
        match=r"hardware errors on id 22 \(leg2_elbow\): overload, "
        r"id 33 \(leg3_wrist\): input voltage\+overheating",
    ):
        asyncio.run(servos.start())


def test_a_missing_port_is_a_one_line_driver_error() -> None:
    with pytest.raises(DriverError, match="cannot open servo bus /dev/no-such-port"):
        DynamixelBus.open("/dev/no-such-port", 3_000_000)


class StillMocap:
    """The robot standing at the origin, seen at 100 Hz."""

    malformed = 0

    async def frames(self) -> AsyncIterator[MocapFrame]:
        loop = asyncio.get_running_loop()
        while True:
            now = loop.time()
            yield MocapFrame(now, now, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))
            await asyncio.sleep(0.01)


def run_until_a_fault(sim_bus: SimulatedServoBus, inject):  # type: ignore[no-untyped-def]
    """A random-variant session on the real-robot driver, ``inject()`` called after each
    episode; returns its summary and the ``/safety`` messages."""
    from rfqd_rt import messages as msg
    from rfqd_rt.algorithm import RFQD
    from scheduler.session import Session

    config = servo_config(
        sim_bus.port, "run.variant=random", "controller.execution_s=0.3",
        "watchdog.on_safety_stop=end", "run.robot=qutee",
    )  # fmt: skip
    events: list[msg.SafetyMessage] = []

    async def main():  # type: ignore[no-untyped-def]
        servos = open_servos(sim_bus, "run.variant=random")
        await servos.start()
        session = Session(
            config=config, robot=servos, mocap=StillMocap(), algorithm=RFQD(config),
            on_episode=lambda report: inject(),
        )  # fmt: skip
        session.bus.subscribe(msg.SafetyMessage, events.append, remote=False)
        try:
            return await asyncio.wait_for(session.run(), timeout=60)
        finally:
            await servos.close()

    return asyncio.run(main()), events


def test_a_servo_failing_mid_run_stops_the_robot_and_ends_cleanly(
    sim_bus: SimulatedServoBus,
) -> None:
    """A session on the real-robot driver: the fault surfaces as a stop, torque goes off."""
    from scheduler.episode import StopReason

    summary, events = run_until_a_fault(sim_bus, lambda: sim_bus.inject(23, Fault.NO_ANSWER))
    assert summary.stop_reason == StopReason.DRIVER_FAULT
    assert summary.evaluations == 1
    faults = [e for e in events if e.event == "fault"]
    assert len(faults) == 1
    assert faults[0].cause.startswith("driver fault: servo 23 (leg2_wrist) failed: ")
    sim_bus.wait_until_idle()
    assert not any(sim_bus.torque(i) for i in IDS)


@pytest.mark.parametrize(
    ("bits", "named"), [(0x20, "overload"), (0x04, "overheating"), (0x01, "input voltage"),
                        (0x10, "electrical shock"), (0x08, "motor encoder")],
)  # fmt: skip
def test_a_hardware_error_mid_run_stops_the_robot_naming_servo_and_bit(
    sim_bus: SimulatedServoBus, bits: int, named: str
) -> None:
    from scheduler.episode import StopReason

    summary, events = run_until_a_fault(sim_bus, lambda: sim_bus.set_hardware_error(21, bits))
    assert summary.stop_reason == StopReason.DRIVER_FAULT
    (fault,) = [e for e in events if e.event == "fault"]
    assert fault.cause == f"driver fault: servo 21 (leg2_shoulder): hardware error: {named}"
