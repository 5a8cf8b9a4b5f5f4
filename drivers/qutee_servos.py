"""The real Qutee as a :class:`~drivers.interface.RobotDriver`: 12 XL330s on a Dynamixel bus.

Every bus transaction runs on one dedicated I/O thread, so serial I/O never blocks the
event loop and transactions never interleave. Per control tick the runtime makes one sync
write of the 12 goal positions (address 116, 4 bytes) and one (fast) sync read of present
velocity and position (addresses 128-135); targets beyond ``[servos]`` limits are clamped
and counted, never sent raw.

Joint angle and servo tick: ``ticks = 2048 + sign * (angle - offset) * 4096 / 2 pi`` (the
XL330 turns 4096 ticks per revolution, 2048 at the centre), velocity in units of 0.229 rpm.

:meth:`QuteeServos.start` pings every id and refuses to start (:class:`ServoStartupError`,
one line naming what is wrong) on missing ids, wrong model numbers or hardware-error bits;
it then writes the return delay. :meth:`close` turns the torque off (the robot sinks down).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from drivers import dynamixel_protocol as dxl
from drivers.dynamixel_bus import DynamixelBus, ServoBusError, ServoStatusError
from drivers.interface import DriverError, JointState
from drivers.simulated_servo_bus import XL330
from rfqd_rt.config import RobotConfig, ServosConfig
from rfqd_rt.controller import JOINT_NAMES

__all__ = [
    "HardwareReport",
    "QuteeServos",
    "ServoFaultError",
    "ServoStartupError",
    "angles_to_ticks",
    "hardware_error_text",
    "ticks_to_angles",
]

T = TypeVar("T")

_TICKS_PER_RAD = XL330.TICKS_PER_TURN / (2 * math.pi)
_RAD_S_PER_UNIT = XL330.VELOCITY_UNIT_RPM * 2 * math.pi / 60.0
# Standing: poll the joints this often until they are within tolerance, at most stand_s.
_STAND_POLL_S = 0.05


class ServoFaultError(DriverError):
    """One servo failed (named with its joint in the message)."""

    def __init__(self, servo_id: int, message: str) -> None:
        self.servo_id = servo_id
        super().__init__(message)


class ServoStartupError(DriverError):
    """The servo bus is not the Qutee the config describes; the message says what differs."""


def angles_to_ticks(angles_rad: np.ndarray, config: ServosConfig) -> np.ndarray:
    signs, offsets = np.array(config.signs), np.array(config.offsets_rad)
    return np.rint(XL330.CENTRE_TICK + signs * (angles_rad - offsets) * _TICKS_PER_RAD).astype(int)


def ticks_to_angles(ticks: np.ndarray, config: ServosConfig) -> np.ndarray:
    signs, offsets = np.array(config.signs), np.array(config.offsets_rad)
    return signs * (np.asarray(ticks) - XL330.CENTRE_TICK) / _TICKS_PER_RAD + offsets


@dataclass(frozen=True, slots=True)
class HardwareReport:
    """What :meth:`QuteeServos.start` found on the bus."""

    models: dict[int, int]  # id -> model number
    firmware: dict[int, int]
    hardware_errors: dict[int, int]  # id -> Hardware Error Status bits (0: none)
    missing: list[int]  # ids that did not answer
    positions_rad: np.ndarray | None  # joint order; None when a servo is missing


class QuteeServos:
    """The real robot's 12 servos (module docstring)."""

    def __init__(
        self, bus: DynamixelBus, config: ServosConfig, robot: RobotConfig, *,
        clock: Callable[[], float] | None = None,
    ) -> None:  # fmt: skip
        self.bus = bus
        self.config = config
        self.robot_config = robot
        self.ids = list(config.ids)
        self._lower = np.array(config.lower_limits_rad)
        self._upper = np.array(config.upper_limits_rad)
        self.joint_limits_rad = tuple(
            float(min(-lo, hi)) for lo, hi in zip(self._lower, self._upper, strict=True)
        )
        self._io = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="servo-io")
        self._clock = clock
        self.clamped_targets = 0
        self.torque_on = False
        self._closed = False

    async def _on_io(self, function: Callable[..., T], *args) -> T:  # type: ignore[no-untyped-def]
        return await asyncio.get_running_loop().run_in_executor(self._io, function, *args)

    def _now(self) -> float:
        return self._clock() if self._clock is not None else asyncio.get_running_loop().time()

    # -- startup -------------------------------------------------------------------------------

    def _survey(self) -> HardwareReport:
        models, firmware, errors, missing = {}, {}, {}, []
        for servo_id in self.ids:
            try:
                models[servo_id], firmware[servo_id], alert = self.bus.ping(
                    servo_id, allow_alert=True
                )
            except ServoBusError:
                missing.append(servo_id)
                continue
            status = self.bus.read(servo_id, XL330.HARDWARE_ERROR_STATUS, 1, allow_alert=True)
            errors[servo_id] = status[0] or (0x80 if alert else 0)
        positions = None if missing else self._read_state(allow_alert=True)[0]
        return HardwareReport(models, firmware, errors, missing, positions)

    def problems(self, report: HardwareReport) -> list[str]:
        """What makes ``report`` not the configured Qutee, one line each (empty: all good)."""
        found = []
        if report.missing:
            names = ", ".join(self.joint_of(i) for i in report.missing)
            found.append(
                f"servos {report.missing} did not answer a ping on {self.config.port}: "
                f"{names} ({len(self.ids) - len(report.missing)} of {len(self.ids)} did): check "
                "power, wiring, ids and servos.baudrate"
            )
        wrong = {i: m for i, m in report.models.items() if m != self.config.model_number}
        if wrong:
            models = set(wrong.values())
            which = (
                f"all {len(wrong)} servos report model {models.pop()}"
                if len(wrong) == len(self.ids) and len(models) == 1
                else ", ".join(f"id {i}: {m}" for i, m in wrong.items())
            )
            found.append(
                f"wrong servo models ({which}): servos.model_number is "
                f"{self.config.model_number} (XL330-M288-T: 1200)"
            )
        alerts = {i: e for i, e in report.hardware_errors.items() if e}
        if alerts:
            found.append(
                "hardware errors on "
                + ", ".join(
                    f"id {i} ({self.joint_of(i)}): {hardware_error_text(e)}"
                    for i, e in alerts.items()
                )
                + ": fix the cause, then reboot those servos (or power-cycle the robot)"
            )
        return found

    async def survey(self) -> HardwareReport:
        """Ping every servo, read its model, firmware, hardware errors and position."""
        return await self._on_io(self._survey)

    async def start(self) -> HardwareReport:
        """Check the bus is this Qutee (module docstring) and write the return delay."""
        report = await self.survey()
        problems = self.problems(report)
        if problems:
            raise ServoStartupError("; ".join(problems))
        delay = bytes([self.config.return_delay_us // 2])
        for servo_id in self.ids:
            await self._on_io(self.bus.write, servo_id, XL330.RETURN_DELAY_TIME, delay)
        return report

    # -- RobotDriver ---------------------------------------------------------------------------

    async def set_torque(self, enabled: bool) -> None:
        value = b"\x01" if enabled else b"\x00"
        await self._on_io(
            self.bus.sync_write, XL330.TORQUE_ENABLE, 1, dict.fromkeys(self.ids, value)
        )
        self.torque_on = enabled

    def clamp(self, targets_rad: np.ndarray) -> np.ndarray:
        targets = np.asarray(targets_rad, dtype=float)
        if targets.shape != (12,) or not np.all(np.isfinite(targets)):
            raise ValueError(f"joint targets: need 12 finite angles, got {targets!r}")
        clamped = np.clip(targets, self._lower, self._upper)
        self.clamped_targets += int(np.count_nonzero(clamped != targets))
        return clamped

    async def send_joint_targets(self, targets_rad: np.ndarray) -> None:
        ticks = angles_to_ticks(self.clamp(targets_rad), self.config)
        data = {
            i: int(t).to_bytes(4, "little", signed=True)
            for i, t in zip(self.ids, ticks, strict=True)
        }
        await self._on_io(self.bus.sync_write, XL330.GOAL_POSITION, 4, data)

    def joint_of(self, servo_id: int) -> str:
        """The joint servo ``servo_id`` drives (``leg2_elbow``), or ``not a joint``."""
        return JOINT_NAMES[self.ids.index(servo_id)] if servo_id in self.ids else "not a joint"

    def _named(self, error: DriverError) -> DriverError:
        """``error`` saying which servo and joint it is about, and for a hardware alert,
        which Hardware Error Status bits (read from the servo)."""
        if isinstance(error, ServoStatusError):
            servo_id = error.servo_id
            text = dxl.describe_error(error.error)
            if error.error & dxl.HARDWARE_ALERT:
                try:
                    bits = self.bus.read(servo_id, XL330.HARDWARE_ERROR_STATUS, 1, allow_alert=True)
                    text = f"hardware error: {hardware_error_text(bits[0] or 0x80)}"
                except DriverError:
                    text = "hardware alert (its error status did not read back)"
            return ServoFaultError(
                servo_id, f"servo {servo_id} ({self.joint_of(servo_id)}): {text}"
            )
        if isinstance(error, ServoBusError) and len(error.servo_ids) == 1:
            servo_id = error.servo_ids[0]
            return ServoFaultError(
                servo_id, f"servo {servo_id} ({self.joint_of(servo_id)}) failed: {error}"
            )
        return error

    def _read_state(self, *, allow_alert: bool = False) -> tuple[np.ndarray, np.ndarray]:
        # While running, a hardware alert is a fault (the runtime stops the robot).
        try:
            raw = self.bus.sync_read(
                XL330.PRESENT_VELOCITY, 8, self.ids, fast=self.config.fast_sync_read,
                allow_alert=allow_alert,
            )  # fmt: skip
        except (ServoBusError, ServoStatusError) as err:
            raise self._named(err) from None
        velocity = np.array([int.from_bytes(raw[i][:4], "little", signed=True) for i in self.ids])
        position = np.array([int.from_bytes(raw[i][4:], "little", signed=True) for i in self.ids])
        signs = np.array(self.config.signs)
        return ticks_to_angles(position, self.config), signs * velocity * _RAD_S_PER_UNIT

    async def read_joint_state(self) -> JointState:
        positions, velocities = await self._on_io(self._read_state)
        return JointState(stamp_s=self._now(), positions_rad=positions, velocities_rad_s=velocities)

    async def stand(self) -> None:
        """Torque on, every joint to 0 (clamped to the limits), until within tolerance or
        ``robot.stand_s`` has passed."""
        if not self.torque_on:
            await self.set_torque(True)
        target = self.clamp(np.zeros(12))
        await self.send_joint_targets(target)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.robot_config.stand_s
        while loop.time() < deadline:
            state = await self.read_joint_state()
            if np.max(np.abs(state.positions_rad - target)) <= self.config.stand_tolerance_rad:
                return
            await asyncio.sleep(_STAND_POLL_S)

    async def close(self) -> None:
        """Torque off (the robot goes limp) and release the port; idempotent."""
        if self._closed:
            return
        try:
            await self._on_io(
                self.bus.sync_write, XL330.TORQUE_ENABLE, 1, dict.fromkeys(self.ids, b"\x00")
            )
            self.torque_on = False
        finally:
            await self.release()

    async def release(self) -> None:
        """Release the port and the I/O thread, leaving the torque as it is; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._io.shutdown(wait=True)
        self.bus.close()


_HARDWARE_BITS = {
    0x01: "input voltage", 0x04: "overheating", 0x08: "motor encoder", 0x10: "electrical shock",
    0x20: "overload",
}  # fmt: skip


def hardware_error_text(bits: int) -> str:
    """Hardware Error Status bits in words (0x80: an alert without readable bits)."""
    names = [name for bit, name in _HARDWARE_BITS.items() if bits & bit]
    return "+".join(names) or f"0x{bits:02x}"
