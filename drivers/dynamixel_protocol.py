"""Dynamixel Protocol 2.0 packets, pure: building instructions and parsing status replies.

Packet layout (little-endian 16-bit fields)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS... | CRC_L CRC_H

``LEN`` counts INST, the (stuffed) parameters and the CRC. The CRC is CRC-16 with
polynomial 0x8005, initial value 0, no reflection (what ROBOTIS calls CRC-16 IBM/ANSI),
over everything from the header to the last parameter. *Byte stuffing*: in the
instruction and parameters, every ``FF FF FD`` gets an extra ``FD`` so that a header never
appears inside a packet. A status reply has INST = 0x55, then an error byte, then its
parameters. A *fast sync read* reply is one packet from ID 0xFE holding, per servo,
``ERR ID DATA... CRC`` where each CRC covers the packet so far and the last is the
packet's own; it is not stuffed.

Parsing raises a :class:`ProtocolError` subclass naming what is wrong: a bad header, a
bad CRC, a wrong length, or a status whose error byte is set (:class:`StatusError`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

__all__ = [
    "BROADCAST_ID",
    "HEADER",
    "BadCrcError",
    "BadHeaderError",
    "BadLengthError",
    "Instruction",
    "MissingRepliesError",
    "ProtocolError",
    "StatusError",
    "StatusPacket",
    "crc16",
    "describe_error",
    "fast_sync_read_answered",
    "fast_sync_read_packet",
    "fast_sync_read_status",
    "instruction_packet",
    "packet_length",
    "parse_fast_sync_read",
    "parse_status",
    "ping_packet",
    "read_packet",
    "reboot_packet",
    "status_packet",
    "sync_read_packet",
    "sync_write_packet",
    "unstuffed",
    "write_packet",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
STATUS = 0x55
_MAX_ID = 0xFC


class Instruction:
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REBOOT = 0x08
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A


# The error byte of a status packet: bit 7 is the hardware-alert flag (read address 70,
# Hardware Error Status, for which); bits 0-6 a processing error number.
_ERRORS = {
    1: "result fail",
    2: "instruction error",
    3: "CRC error (the servo got a corrupted packet)",
    4: "data range error",
    5: "data length error",
    6: "data limit error",
    7: "access error",
}
HARDWARE_ALERT = 0x80


class ProtocolError(Exception):
    """A packet that cannot be accepted; the message says why."""


class BadHeaderError(ProtocolError):
    pass


class BadCrcError(ProtocolError):
    pass


class BadLengthError(ProtocolError):
    pass


class MissingRepliesError(BadLengthError):
    """A fast sync read reply without some servos' blocks: ``missing`` names them."""

    def __init__(self, missing: Sequence[int], detail: str) -> None:
        self.missing = tuple(missing)
        who = ", ".join(str(i) for i in self.missing)
        super().__init__(f"no reply from servo {who} ({detail})")


class StatusError(ProtocolError):
    """A well-formed status whose error byte is set."""

    def __init__(self, servo_id: int, error: int) -> None:
        self.servo_id = servo_id
        self.error = error
        super().__init__(f"servo {servo_id}: {describe_error(error)}")


def describe_error(error: int) -> str:
    """The error byte of a status packet in words."""
    parts = []
    if error & HARDWARE_ALERT:
        parts.append("hardware alert (see Hardware Error Status, address 70)")
    code = error & 0x7F
    if code:
        parts.append(_ERRORS.get(code, f"error {code}"))
    return ", ".join(parts) or "no error"


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16 (poly 0x8005, init 0, MSB first) of ``data``, continuing from ``crc``."""
    for byte in bytes(data):
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def _u16(value: int) -> bytes:
    return int(value).to_bytes(2, "little")


def _check_id(servo_id: int, *, broadcast: bool = False) -> None:
    top = BROADCAST_ID if broadcast else _MAX_ID
    if not 0 <= servo_id <= top:
        raise ValueError(f"servo id {servo_id}: must be 0-{top}")


def _stuffed(length_bytes: bytes, body: bytes) -> bytes:
    """``body`` (instruction and parameters) with an FD added after every FF FF FD.

    The lookback reaches into the (unstuffed) length bytes, as the ROBOTIS SDK's does.
    """
    original = length_bytes + body
    out = bytearray()
    for i in range(2, len(original)):
        out.append(original[i])
        if original[i] == 0xFD and original[i - 1] == 0xFF and original[i - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def instruction_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """An instruction packet (stuffed, with its CRC)."""
    _check_id(servo_id, broadcast=True)
    body = bytes([instruction]) + bytes(params)
    raw_length = _u16(len(body) + 2)
    stuffed = _stuffed(raw_length, body)
    head = HEADER + bytes([servo_id]) + _u16(len(stuffed) + 2)
    packet = head + stuffed
    return packet + _u16(crc16(packet))


def ping_packet(servo_id: int) -> bytes:
    return instruction_packet(servo_id, Instruction.PING)


def read_packet(servo_id: int, address: int, length: int) -> bytes:
    return instruction_packet(servo_id, Instruction.READ, _u16(address) + _u16(length))


def write_packet(servo_id: int, address: int, data: bytes) -> bytes:
    return instruction_packet(servo_id, Instruction.WRITE, _u16(address) + bytes(data))


def reboot_packet(servo_id: int) -> bytes:
    return instruction_packet(servo_id, Instruction.REBOOT)


def sync_write_packet(address: int, length: int, data: Mapping[int, bytes]) -> bytes:
    """One packet writing ``length`` bytes at ``address`` of every servo in ``data``."""
    params = bytearray(_u16(address) + _u16(length))
    for servo_id, value in data.items():
        _check_id(servo_id)
        if len(value) != length:
            raise ValueError(
                f"sync write: servo {servo_id} data is {len(value)} bytes, not {length}"
            )
        params += bytes([servo_id]) + bytes(value)
    return instruction_packet(BROADCAST_ID, Instruction.SYNC_WRITE, bytes(params))


def _sync_read(instruction: int, address: int, length: int, ids: Sequence[int]) -> bytes:
    for servo_id in ids:
        _check_id(servo_id)
    return instruction_packet(BROADCAST_ID, instruction, _u16(address) + _u16(length) + bytes(ids))


def sync_read_packet(address: int, length: int, ids: Sequence[int]) -> bytes:
    """Each servo of ``ids`` answers, in order, with its own status packet."""
    return _sync_read(Instruction.SYNC_READ, address, length, ids)


def fast_sync_read_packet(address: int, length: int, ids: Sequence[int]) -> bytes:
    """The servos of ``ids`` answer together in one packet (:func:`parse_fast_sync_read`)."""
    return _sync_read(Instruction.FAST_SYNC_READ, address, length, ids)


# -- status packets ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StatusPacket:
    servo_id: int
    error: int
    params: bytes

    @property
    def hardware_alert(self) -> bool:
        return bool(self.error & HARDWARE_ALERT)


def status_packet(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet as a servo sends it (the simulated bus's side)."""
    return instruction_packet(servo_id, STATUS, bytes([error]) + bytes(params))


def unstuffed(body: bytes, before: bytes) -> bytes:
    """``body`` without the FD stuffed after each FF FF FD (``before``: the length bytes,
    for the lookback)."""
    out = bytearray(before)
    i = 0
    while i < len(body):
        out.append(body[i])
        if out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # the stuffing byte
        i += 1
    return bytes(out[len(before) :])


def packet_length(buffer: bytes) -> int | None:
    """The whole length of the packet ``buffer`` starts with, once its header is in."""
    if len(buffer) < 7:
        return None
    return 7 + int.from_bytes(buffer[5:7], "little")


def _split(packet: bytes) -> tuple[int, bytes]:
    """Check header, length and CRC; return the id and the (stuffed) body before the CRC."""
    if len(packet) < 11:
        raise BadLengthError(f"status packet of {len(packet)} bytes: at least 11 expected")
    if packet[:4] != HEADER:
        raise BadHeaderError(f"bad header {packet[:4].hex(' ')}: expected ff ff fd 00")
    expected = packet_length(packet)
    if expected != len(packet):
        raise BadLengthError(f"length field says {expected} bytes, the packet has {len(packet)}")
    crc = int.from_bytes(packet[-2:], "little")
    if crc16(packet[:-2]) != crc:
        raise BadCrcError(f"bad CRC {crc:04x}: computed {crc16(packet[:-2]):04x}")
    return packet[4], packet[7:-2]


def parse_status(
    packet: bytes, *, expected_id: int | None = None, allow_alert: bool = False
) -> StatusPacket:
    """The status packet ``packet`` (exactly one, stuffed as sent); raises
    :class:`ProtocolError` if malformed and :class:`StatusError` if its error byte is set.
    With ``allow_alert`` a hardware alert alone (the instruction was carried out; address
    70 says why the servo is unhappy) is returned, not raised."""
    servo_id, body = _split(bytes(packet))
    body = unstuffed(body, packet[5:7])
    if not body or body[0] != STATUS:
        raise BadHeaderError(f"instruction {body[:1].hex() or 'none'}: a status packet has 55")
    if len(body) < 2:
        raise BadLengthError("status packet without an error byte")
    if expected_id is not None and servo_id != expected_id:
        raise BadHeaderError(f"status from servo {servo_id}, expected servo {expected_id}")
    status = StatusPacket(servo_id, body[1], body[2:])
    if status.error & ~(HARDWARE_ALERT if allow_alert else 0):
        raise StatusError(servo_id, status.error)
    return status


def fast_sync_read_status(answers: Sequence[tuple[int, int, bytes]]) -> bytes:
    """The one packet of a fast sync read reply for ``(id, error, data)`` answers."""
    packet = bytearray(HEADER + bytes([BROADCAST_ID]))
    length = 1 + sum(4 + len(data) for _, _, data in answers)
    packet += _u16(length) + bytes([STATUS])
    for servo_id, error, data in answers:
        packet += bytes([error, servo_id]) + bytes(data)
        packet += _u16(crc16(packet))
    return bytes(packet)


def fast_sync_read_answered(body: bytes, length: int) -> list[int]:
    """The ids whose blocks are in a fast sync read reply's ``body`` (its bytes after the
    length field: the status instruction, then one block per servo that answered), even
    when the reply is short: who answered, so that who did not can be named."""
    block = length + 4
    answered = []
    for start in range(1, len(body) - 1, block):
        if start + 2 + length > len(body):
            break
        answered.append(body[start + 1])
    return answered


def parse_fast_sync_read(
    packet: bytes, ids: Sequence[int], length: int, *, allow_alert: bool = False
) -> dict[int, bytes]:
    """``{id: data}`` from a fast sync read reply for ``ids`` reading ``length`` bytes
    (``allow_alert`` as in :func:`parse_status`)."""
    servo_id, body = _split(bytes(packet))
    if servo_id != BROADCAST_ID:
        raise BadHeaderError(f"fast sync read reply from id {servo_id}, expected fe")
    if not body or body[0] != STATUS:
        raise BadHeaderError("fast sync read reply is not a status packet")
    block = length + 4
    expected = 1 + block * len(ids) - 2  # the last block's CRC is the packet's, split off
    if len(body) != expected:
        detail = (
            f"fast sync read reply holds {len(body)} bytes of data, {expected} expected "
            f"for {len(ids)} servos x {length} bytes"
        )
        missing = [i for i in ids if i not in fast_sync_read_answered(body, length)]
        raise MissingRepliesError(missing, detail) if missing else BadLengthError(detail)
    out: dict[int, bytes] = {}
    for k, wanted in enumerate(ids):
        start = 1 + k * block
        error, got = body[start], body[start + 1]
        if got != wanted:
            raise BadHeaderError(f"fast sync read reply: servo {got} where {wanted} was expected")
        if error & ~(HARDWARE_ALERT if allow_alert else 0):
            raise StatusError(got, error)
        out[got] = bytes(body[start + 2 : start + 2 + length])
    return out
