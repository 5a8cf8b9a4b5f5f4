"""A bus of simulated XL330 servos on a pseudo-terminal, answering Dynamixel Protocol 2.0.

:class:`SimulatedServoBus` opens a pty pair; its :attr:`port` (the slave side, e.g.
``/dev/pts/7``) is a serial port any client opens with pyserial, the ROBOTIS SDK included
(pyserial's ``loop://`` echoes, it does not answer). A thread reads instruction packets on
the master side and answers as the servos would: ping, read, write, sync write, sync read,
fast sync read and reboot, on a control table per servo (model number, firmware, id,
return delay, torque enable, hardware error status, goal position, present velocity and
position). With torque on, a goal position is reached at once; present velocity is the
last move divided by the time since the previous one.

Faults can be injected per servo (:meth:`inject`): no answer, a corrupted CRC, the error
byte set, or a slow answer; each for a number of transactions or for good. An instruction
packet with a bad CRC is ignored, as a servo does.
"""

from __future__ import annotations

import contextlib
import enum
import math
import os
import select
import threading
import time
import tty
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from drivers import dynamixel_protocol as dxl

__all__ = ["XL330", "Fault", "SimulatedServoBus"]


class XL330:
    """Control-table addresses of the XL330-M288-T used here."""

    MODEL_NUMBER = 0  # 2 bytes
    FIRMWARE_VERSION = 6
    ID = 7
    BAUD_RATE = 8
    RETURN_DELAY_TIME = 9  # 2 us units
    OPERATING_MODE = 11
    TORQUE_ENABLE = 64
    HARDWARE_ERROR_STATUS = 70
    GOAL_POSITION = 116  # 4 bytes
    PRESENT_VELOCITY = 128  # 4 bytes, signed, 0.229 rpm
    PRESENT_POSITION = 132  # 4 bytes, signed, 4096 per turn
    MODEL = 1200
    CENTRE_TICK = 2048
    TICKS_PER_TURN = 4096
    VELOCITY_UNIT_RPM = 0.229
    TABLE_SIZE = 228


class Fault(enum.Enum):
    NO_ANSWER = "no answer"
    BAD_CRC = "corrupted CRC"
    ERROR_BIT = "error bit set"
    SLOW = "slow answer"


@dataclass
class _Injected:
    fault: Fault
    remaining: int | None  # transactions still affected (None: for good)
    delay_s: float | None  # a slow answer's hold (None: until the client sends again)
    error: int


class _Servo:
    def __init__(self, servo_id: int, model: int) -> None:
        self.table = bytearray(XL330.TABLE_SIZE)
        self.table[XL330.MODEL_NUMBER : XL330.MODEL_NUMBER + 2] = model.to_bytes(2, "little")
        self.table[XL330.FIRMWARE_VERSION] = 52
        self.table[XL330.ID] = servo_id
        self.table[XL330.BAUD_RATE] = 5  # 3 Mbps
        self.table[XL330.RETURN_DELAY_TIME] = 250
        self.table[XL330.OPERATING_MODE] = 3  # position control
        self.set_int(XL330.GOAL_POSITION, XL330.CENTRE_TICK)
        self.set_int(XL330.PRESENT_POSITION, XL330.CENTRE_TICK)
        self.last_move_s = time.monotonic()

    def get_int(self, address: int) -> int:
        return int.from_bytes(self.table[address : address + 4], "little", signed=True)

    def set_int(self, address: int, value: int) -> None:
        self.table[address : address + 4] = int(value).to_bytes(4, "little", signed=True)

    def write(self, address: int, data: bytes) -> None:
        self.table[address : address + len(data)] = data
        if address <= XL330.GOAL_POSITION < address + len(data) and self.table[XL330.TORQUE_ENABLE]:
            now = time.monotonic()
            old, new = self.get_int(XL330.PRESENT_POSITION), self.get_int(XL330.GOAL_POSITION)
            dt = max(now - self.last_move_s, 1e-3)
            rpm = (new - old) / XL330.TICKS_PER_TURN / dt * 60.0
            self.set_int(XL330.PRESENT_VELOCITY, round(rpm / XL330.VELOCITY_UNIT_RPM))
            self.set_int(XL330.PRESENT_POSITION, new)
            self.last_move_s = now

    @property
    def error_byte(self) -> int:
        return dxl.HARDWARE_ALERT if self.table[XL330.HARDWARE_ERROR_STATUS] else 0


class SimulatedServoBus:
    """Simulated servos behind a pty (module docstring); a context manager."""

    def __init__(
        self, ids: Iterable[int], *, model_number: int = XL330.MODEL,
        models: Mapping[int, int] | None = None,
    ) -> None:  # fmt: skip
        """Servos ``ids``, all of ``model_number`` except those ``models`` names."""
        models = models or {}
        self.servos = {i: _Servo(i, models.get(i, model_number)) for i in ids}
        self._faults: dict[int, _Injected] = {}
        self._lock = threading.Lock()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._busy = False  # handling bytes it has read
        self._thread = threading.Thread(target=self._serve, name="servo-bus", daemon=True)
        self.instructions = 0  # instruction packets received
        self.writes = 0  # write and sync write instructions (anything that may move a servo)
        self.ignored = 0  # bad packets ignored
        self._thread.start()

    # -- test controls -------------------------------------------------------------------------

    def inject(
        self, servo_id: int, fault: Fault, *, times: int | None = None,
        delay_s: float | None = 0.05, error: int = 0x01,
    ) -> None:  # fmt: skip
        """Make ``servo_id`` misbehave for its next ``times`` answers (None: for good).

        A slow answer is held ``delay_s`` (wall s; ``math.inf``: until the bus closes), or
        with ``delay_s=None`` until the next instruction arrives, the client's retry: a
        late answer that lands in the retry however loaded the machine is."""
        with self._lock:
            self._faults[servo_id] = _Injected(fault, times, delay_s, error)

    def set_hardware_error(self, servo_id: int, bits: int) -> None:
        """Set the servo's Hardware Error Status (e.g. 0x20 overload): its answers alert."""
        with self._lock:
            self.servos[servo_id].table[XL330.HARDWARE_ERROR_STATUS] = bits

    def position_ticks(self, servo_id: int) -> int:
        with self._lock:
            return self.servos[servo_id].get_int(XL330.PRESENT_POSITION)

    @property
    def serving(self) -> bool:
        """Whether the thread answering the bus is still running (False after close)."""
        return self._thread.is_alive()

    def torque(self, servo_id: int) -> bool:
        with self._lock:
            return bool(self.servos[servo_id].table[XL330.TORQUE_ENABLE])

    # -- serving -------------------------------------------------------------------------------

    def _serve(self) -> None:
        buffer = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.05)
            if not ready:
                continue
            self._busy = True
            try:
                buffer += os.read(self._master, 4096)
            except OSError:
                return
            while not self._stop.is_set():
                packet = self._take_packet(buffer)
                if packet is None:
                    break
                self._handle(packet)
            self._busy = False

    def wait_until_idle(self, timeout_s: float = 2.0) -> None:
        """Until everything written to the bus so far has been handled (a client's last
        sync write has no reply to wait for)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            unread, _, _ = select.select([self._master], [], [], 0)
            if not unread and not self._busy:
                return
            time.sleep(0.001)
        raise TimeoutError(f"simulated servo bus still busy after {timeout_s} s")

    def _take_packet(self, buffer: bytearray) -> bytes | None:
        start = buffer.find(dxl.HEADER)
        if start < 0:
            del buffer[: max(0, len(buffer) - 3)]
            return None
        del buffer[:start]
        length = dxl.packet_length(bytes(buffer))
        if length is None or len(buffer) < length:
            return None
        packet = bytes(buffer[:length])
        del buffer[:length]
        return packet

    def _send(self, data: bytes) -> None:
        if not self._stop.is_set():  # once closing, the fds may be gone (see close)
            os.write(self._master, data)

    def _take_fault(self, servo_id: int) -> _Injected | None:
        """The fault of ``servo_id`` for this answer (one fewer left); under the lock."""
        injected = self._faults.get(servo_id)
        if injected is not None and injected.remaining is not None:
            injected.remaining -= 1
            if injected.remaining <= 0:
                del self._faults[servo_id]
        return injected

    def _answer(self, servo_id: int, params: bytes = b"") -> None:
        """Send servo ``servo_id``'s status packet, unless a fault says otherwise."""
        error = self.servos[servo_id].error_byte
        with self._lock:
            injected = self._take_fault(servo_id)
        if injected is not None and injected.fault is Fault.NO_ANSWER:
            return
        if injected is not None and injected.fault is Fault.ERROR_BIT:
            error |= injected.error
        packet = bytearray(dxl.status_packet(servo_id, error, params))
        if injected is not None and injected.fault is Fault.BAD_CRC:
            packet[-1] ^= 0xFF
        if injected is not None and injected.fault is Fault.SLOW:
            self._hold(injected.delay_s)
        self._send(bytes(packet))

    def _hold(self, delay_s: float | None) -> None:
        """Hold a slow answer (see :meth:`inject`); a close ends the hold."""
        if delay_s is None:
            while not self._stop.is_set():
                ready, _, _ = select.select([self._master], [], [], 0.05)
                if ready:
                    return
        else:
            self._stop.wait(None if math.isinf(delay_s) else delay_s)

    def _handle(self, packet: bytes) -> None:
        crc = int.from_bytes(packet[-2:], "little")
        if dxl.crc16(packet[:-2]) != crc:
            self.ignored += 1
            return
        self.instructions += 1
        target = packet[4]
        body = dxl.unstuffed(packet[7:-2], packet[5:7])
        instruction, params = body[0], body[1:]
        ids = sorted(self.servos) if target == dxl.BROADCAST_ID else [target]
        ids = [i for i in ids if i in self.servos]
        if instruction == dxl.Instruction.PING:
            for i in ids:
                t = self.servos[i].table
                self._answer(i, bytes(t[0:2]) + bytes([t[XL330.FIRMWARE_VERSION]]))
        elif instruction == dxl.Instruction.READ and target in self.servos:
            address, length = _u16(params, 0), _u16(params, 2)
            with self._lock:
                data = bytes(self.servos[target].table[address : address + length])
            self._answer(target, data)
        elif instruction == dxl.Instruction.WRITE and target in self.servos:
            self.writes += 1
            with self._lock:
                self.servos[target].write(_u16(params, 0), bytes(params[2:]))
            self._answer(target)
        elif instruction == dxl.Instruction.REBOOT and target in self.servos:
            with self._lock:
                t = self.servos[target].table
                t[XL330.HARDWARE_ERROR_STATUS] = 0
                t[XL330.TORQUE_ENABLE] = 0
            self._answer(target)
        elif instruction == dxl.Instruction.SYNC_WRITE:
            self.writes += 1
            address, length = _u16(params, 0), _u16(params, 2)
            data = params[4:]
            with self._lock:
                for k in range(0, len(data), length + 1):
                    servo_id = data[k]
                    if servo_id in self.servos:
                        self.servos[servo_id].write(address, bytes(data[k + 1 : k + 1 + length]))
        elif instruction == dxl.Instruction.SYNC_READ:
            address, length = _u16(params, 0), _u16(params, 2)
            for servo_id in params[4:]:
                if servo_id in self.servos:
                    with self._lock:
                        data = bytes(self.servos[servo_id].table[address : address + length])
                    self._answer(servo_id, data)
        elif instruction == dxl.Instruction.FAST_SYNC_READ:
            self._fast_sync_read(_u16(params, 0), _u16(params, 2), list(params[4:]))

    def _fast_sync_read(self, address: int, length: int, ids: list[int]) -> None:
        # The servos answer in turn into one packet: a silent one leaves the packet short.
        answers = []
        corrupt = slow = False
        delay: float | None = None
        for servo_id in ids:
            if servo_id not in self.servos:
                break
            with self._lock:
                injected = self._take_fault(servo_id)
                servo = self.servos[servo_id]
                data = bytes(servo.table[address : address + length])
                error = servo.error_byte
            if injected is not None and injected.fault is Fault.NO_ANSWER:
                break
            if injected is not None and injected.fault is Fault.ERROR_BIT:
                error |= injected.error
            corrupt |= injected is not None and injected.fault is Fault.BAD_CRC
            if injected is not None and injected.fault is Fault.SLOW:
                slow = True
                delay = injected.delay_s
            answers.append((servo_id, error, data))
        if not answers:
            return
        packet = bytearray(dxl.fast_sync_read_status(answers))
        if len(answers) < len(ids):  # the rest never came: no valid end to the packet
            packet = packet[:-2]
        if corrupt:
            packet[-1] ^= 0xFF
        if slow:
            self._hold(delay)
        self._send(bytes(packet))

    # -- lifetime ------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop serving, then close the pty. The thread is joined first: a thread still
        answering after its fds are closed writes into whatever the next pty reuses their
        numbers for (seen: the next test's silent servo 'answering' a ping). Slow answers
        wait on the stop event, so the join takes at most one select period (50 ms)."""
        self._stop.set()
        self._thread.join(timeout=10.0)
        if self._thread.is_alive():
            raise RuntimeError("simulated servo bus thread did not stop within 10 s")
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> SimulatedServoBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _u16(data: bytes, offset: int) -> int:
    return int.from_bytes(data[offset : offset + 2], "little")
