"""Dynamixel Protocol 2.0 transactions over a serial port (pyserial), with retries.

:class:`DynamixelBus` is blocking and not thread-safe: one caller at a time, which is the
:class:`drivers.qutee_servos.QuteeServos` I/O thread. Each transaction writes one
instruction packet and reads the expected replies until the packet timeout; a timeout, a
corrupted reply (bad header, CRC or length) is retried ``retries`` times, then raised as
:class:`ServoBusError` (a :class:`~drivers.interface.DriverError`: the runtime stops the
robot). A reply whose error byte is set is not retried: it is raised as
:class:`ServoStatusError` at once, naming the servo and the error.
"""

from __future__ import annotations

import contextlib
import functools
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import serial

from drivers import dynamixel_protocol as dxl
from drivers.interface import DriverError

__all__ = ["BusStats", "DynamixelBus", "ServoBusError", "ServoStatusError"]


class ServoBusError(DriverError):
    """The bus failed a transaction after its retries (timeouts or corrupted replies);
    ``servo_ids``: the servos that did not answer, when the replies tell."""

    def __init__(self, message: str, servo_ids: tuple[int, ...] = ()) -> None:
        self.servo_ids = tuple(servo_ids)
        super().__init__(message)


class ServoStatusError(DriverError):
    """A servo answered with its error byte set (e.g. a hardware alert)."""

    def __init__(self, servo_id: int, error: int) -> None:
        self.servo_id = servo_id
        self.error = error
        super().__init__(f"servo {servo_id}: {dxl.describe_error(error)}")


# Wait before a retry for what is still on the wire (12 status packets at 1 Mbps: ~2 ms).
_SETTLE_S = 0.003


class _NoReplyError(Exception):
    def __init__(self, servo_id: int | None = None) -> None:
        self.servo_id = servo_id
        super().__init__()


class _CutShortError(dxl.BadLengthError):
    """A reply that stopped arriving mid-packet (``partial``: what did arrive)."""

    def __init__(self, partial: bytes) -> None:
        self.partial = partial
        super().__init__(f"reply cut short after {len(partial)} bytes")


@dataclass
class BusStats:
    transactions: int = 0
    retries: int = 0
    timeouts: int = 0
    corrupt: int = 0
    failures: int = 0
    problems: list[str] = field(default_factory=list)  # the last few reasons for a retry


class DynamixelBus:
    """Protocol 2.0 over ``port`` (an open pyserial port, or anything with its API)."""

    def __init__(self, port: serial.Serial, *, timeout_s: float = 0.01, retries: int = 2) -> None:
        if timeout_s <= 0:
            raise ValueError(f"timeout_s = {timeout_s!r}: must be > 0")
        if retries < 0:
            raise ValueError(f"retries = {retries!r}: must be >= 0")
        self.port = port
        self.timeout_s = timeout_s
        self.retries = retries
        self.stats = BusStats()

    @classmethod
    def open(
        cls, name: str, baudrate: int, *, timeout_s: float = 0.01, retries: int = 2
    ) -> DynamixelBus:
        """Open the serial port ``name``; a missing or busy port is a one-line DriverError."""
        try:
            port = serial.Serial(name, baudrate=baudrate, timeout=0, write_timeout=1.0)
        except (serial.SerialException, ValueError) as err:
            raise DriverError(f"cannot open servo bus {name} at {baudrate} bit/s: {err}") from None
        return cls(port, timeout_s=timeout_s, retries=retries)

    def close(self) -> None:
        self.port.close()

    # -- transactions ---------------------------------------------------------------------------

    def _read_packet(self, deadline: float, buffer: bytearray) -> bytes:
        """The next whole packet from the port (a header, then its announced length)."""
        while True:
            start = buffer.find(dxl.HEADER)
            if start > 0:
                del buffer[:start]
            if start >= 0:
                length = dxl.packet_length(bytes(buffer))
                if length is not None and len(buffer) >= length:
                    packet = bytes(buffer[:length])
                    del buffer[:length]
                    return packet
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                if buffer:
                    raise _CutShortError(bytes(buffer))
                raise _NoReplyError()
            length = dxl.packet_length(bytes(buffer)) if start >= 0 else None
            wanted = (length - len(buffer)) if length is not None else 7 - len(buffer)
            self.port.timeout = remaining
            buffer += self.port.read(max(1, wanted, self.port.in_waiting))

    def _transact(self, packet: bytes, replies, what: str):  # type: ignore[no-untyped-def]
        """Send ``packet`` and return ``replies(read)`` (a function reading the replies it
        expects with ``read()``), retrying timeouts and corrupted replies."""
        self.stats.transactions += 1
        for attempt in range(self.retries + 1):
            self.port.reset_input_buffer()
            self.port.write(packet)
            self.port.flush()
            deadline = time.monotonic() + self.timeout_s
            buffer = bytearray()
            try:
                return replies(functools.partial(self._read_packet, deadline, buffer))
            except dxl.StatusError as err:
                raise ServoStatusError(err.servo_id, err.error) from None
            except _NoReplyError as err:
                self.stats.timeouts += 1
                who = f" from servo {err.servo_id}" if err.servo_id is not None else ""
                reason = f"{what}: no answer{who} within {self.timeout_s * 1e3:.0f} ms"
                silent = (err.servo_id,) if err.servo_id is not None else ()
            except dxl.MissingRepliesError as err:
                self.stats.corrupt += 1
                reason, silent = f"{what}: {err}", err.missing
            except dxl.ProtocolError as err:
                self.stats.corrupt += 1
                reason, silent = f"{what}: {err}", ()
            self.stats.problems = [*self.stats.problems[-4:], reason]
            if attempt < self.retries:
                self.stats.retries += 1
                # Replies to the failed attempt may still be arriving: let them land, then
                # drop them, so that the retry does not read a stale answer as its own.
                time.sleep(_SETTLE_S)
        self.stats.failures += 1
        raise ServoBusError(f"{reason} (after {self.retries + 1} attempts)", silent)

    def ping(self, servo_id: int, *, allow_alert: bool = False) -> tuple[int, int, bool]:
        """(model number, firmware version, hardware alert) of ``servo_id``."""
        status = self._transact(
            dxl.ping_packet(servo_id),
            lambda read: dxl.parse_status(read(), expected_id=servo_id, allow_alert=allow_alert),
            f"ping servo {servo_id}",
        )
        if len(status.params) != 3:
            raise ServoBusError(f"ping servo {servo_id}: {len(status.params)} bytes, 3 expected")
        return int.from_bytes(status.params[:2], "little"), status.params[2], status.hardware_alert

    def read(self, servo_id: int, address: int, length: int, *, allow_alert: bool = False) -> bytes:
        return self._transact(
            dxl.read_packet(servo_id, address, length),
            lambda read: _data(read(), servo_id, length, allow_alert),
            f"read {length} bytes at {address} of servo {servo_id}",
        )  # fmt: skip

    def write(self, servo_id: int, address: int, data: bytes) -> None:
        self._transact(
            dxl.write_packet(servo_id, address, data),
            lambda read: dxl.parse_status(read(), expected_id=servo_id),
            f"write at {address} of servo {servo_id}",
        )

    def reboot(self, servo_id: int) -> None:
        self._transact(
            dxl.reboot_packet(servo_id),
            lambda read: dxl.parse_status(read(), expected_id=servo_id),
            f"reboot servo {servo_id}",
        )

    def sync_write(self, address: int, length: int, data: Mapping[int, bytes]) -> None:
        """Write to every servo in ``data`` in one packet (no replies)."""
        self.stats.transactions += 1
        self.port.write(dxl.sync_write_packet(address, length, data))
        self.port.flush()

    def answers_ping(self, servo_id: int) -> bool:
        """One ping, no retry: does ``servo_id`` answer within the timeout? Replies of other
        servos (a slow one's late answer) are skipped, not taken for this one's."""
        self.port.reset_input_buffer()
        self.port.write(dxl.ping_packet(servo_id))
        self.port.flush()
        deadline = time.monotonic() + self.timeout_s
        buffer = bytearray()
        while True:
            try:
                packet = self._read_packet(deadline, buffer)
            except (_NoReplyError, dxl.ProtocolError):
                return False
            with contextlib.suppress(dxl.ProtocolError):
                if dxl.parse_status(packet, allow_alert=True).servo_id == servo_id:
                    return True

    def silent_among(self, ids: Sequence[int]) -> list[int]:
        """The servos of ``ids`` that do not answer a ping (a failed read's diagnosis)."""
        time.sleep(_SETTLE_S)
        return [i for i in ids if not self.answers_ping(i)]

    def sync_read(
        self, address: int, length: int, ids: Sequence[int], *, fast: bool = True,
        allow_alert: bool = False,
    ) -> dict[int, bytes]:  # fmt: skip
        """``{id: data}`` of every servo in ``ids`` (one fast reply, or one reply each).

        When it fails and the replies do not tell who is silent (none answered, or a slow
        one held all back), each servo is pinged once to name those that do not answer.
        """
        try:
            return self._sync_read(address, length, list(ids), fast, allow_alert)
        except ServoBusError as err:
            if len(err.servo_ids) == 1:
                raise
            # In a fast reply every servo after a silent one is missing too; a slow one
            # holds back all: ask each suspect on its own.
            silent = self.silent_among(list(err.servo_ids) or list(ids))
            if silent and len(silent) <= len(ids) // 2:
                who = (f"servo {silent[0]} does not" if len(silent) == 1
                       else f"servos {', '.join(map(str, silent))} do not")  # fmt: skip
                raise ServoBusError(f"{err}; {who} answer a ping", tuple(silent)) from None
            # Most of them silent is the bus's trouble (power, cable, a servo holding the
            # line), not theirs: naming them all would point at the wrong thing.
            said = (
                f"{len(silent)} of {len(ids)} servos do not answer a ping: the bus, its power "
                "or one servo holding it"
                if silent
                else "every servo answers a ping"
            )
            raise ServoBusError(f"{err}; {said}", err.servo_ids) from None

    def _sync_read(
        self, address: int, length: int, ids: list[int], fast: bool, allow_alert: bool
    ) -> dict[int, bytes]:
        if fast:

            def fast_reply(read):  # type: ignore[no-untyped-def]
                try:
                    packet = read()
                except _CutShortError as err:  # name who is missing from what did arrive
                    answered = dxl.fast_sync_read_answered(err.partial[7:], length)
                    raise dxl.MissingRepliesError(
                        [i for i in ids if i not in answered] or ids, str(err)
                    ) from None
                except _NoReplyError:
                    raise dxl.MissingRepliesError(ids, "no reply at all") from None
                return dxl.parse_fast_sync_read(packet, ids, length, allow_alert=allow_alert)

            return self._transact(
                dxl.fast_sync_read_packet(address, length, ids), fast_reply,
                f"fast sync read of {len(ids)} servos",
            )  # fmt: skip

        def replies(read):  # type: ignore[no-untyped-def]
            out = {}
            for i in ids:
                try:
                    out[i] = _data(read(), i, length, allow_alert)
                except _NoReplyError:
                    # Nothing at all: the replies do not say who (a slow servo holds back
                    # the rest); else the first missing one is named.
                    raise _NoReplyError(i if out else None) from None
                except _CutShortError as err:
                    raise dxl.MissingRepliesError([i], str(err)) from None
            return out

        return self._transact(
            dxl.sync_read_packet(address, length, ids), replies,
            f"sync read of {len(ids)} servos",
        )  # fmt: skip


def _data(packet: bytes, servo_id: int, length: int, allow_alert: bool) -> bytes:
    """The ``length`` data bytes of ``servo_id``'s status reply ``packet``."""
    status = dxl.parse_status(packet, expected_id=servo_id, allow_alert=allow_alert)
    if len(status.params) != length:
        raise dxl.BadLengthError(
            f"servo {servo_id}: {len(status.params)} bytes read, {length} expected"
        )
    return status.params
