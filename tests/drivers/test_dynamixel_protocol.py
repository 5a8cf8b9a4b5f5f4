"""drivers.dynamixel_protocol against the official ROBOTIS SDK as the reference peer."""

from __future__ import annotations

import pytest
from dynamixel_sdk import GroupSyncRead, GroupSyncWrite, PacketHandler

from drivers import dynamixel_protocol as dxl

QUTEE_IDS = [11, 12, 13, 21, 22, 23, 31, 32, 33, 41, 42, 43]


class CapturePort:
    """Enough of the SDK's PortHandler to capture what it sends (nothing answers)."""

    def __init__(self) -> None:
        self.is_using = False
        self.sent: list[bytes] = []

    def clearPort(self) -> None:  # noqa: N802 (the SDK's names)
        pass

    def writePort(self, packet) -> int:  # noqa: N802
        self.sent.append(bytes(packet))
        return len(packet)

    def readPort(self, length: int) -> bytes:  # noqa: N802
        return b""

    def setPacketTimeout(self, length) -> None:  # noqa: N802
        pass

    def setPacketTimeoutMillis(self, ms) -> None:  # noqa: N802
        pass

    def isPacketTimeout(self) -> bool:  # noqa: N802
        return True


def test_the_e_manual_ping_example() -> None:
    assert dxl.ping_packet(1).hex(" ") == "ff ff fd 00 01 03 00 01 19 4e"


@pytest.mark.parametrize("servo_id", [0, 1, 11, 43, 252])
def test_ping_is_byte_identical_to_the_sdk(servo_id: int) -> None:
    port = CapturePort()
    PacketHandler(2.0).ping(port, servo_id)
    assert port.sent == [dxl.ping_packet(servo_id)]


def _goal_positions(offset: int) -> dict[int, bytes]:
    return {i: (offset + 37 * i).to_bytes(4, "little", signed=True) for i in QUTEE_IDS}


# Data that needs byte stuffing (ff ff fd) is left out of the SDK comparisons: the SDK
# (4.1.0) computes the stuffed packet but sends the unstuffed one (txPacket drops
# addStuffing's result when the packet grows), which real servos would misread; ours
# stuffs per the protocol (test_stuffing_round_trips_through_a_status_packet).
@pytest.mark.parametrize("offset", [0, 2048, -500])
def test_sync_write_is_byte_identical_to_the_sdk(offset: int) -> None:
    port = CapturePort()
    group = GroupSyncWrite(port, PacketHandler(2.0), 116, 4)
    data = _goal_positions(offset)
    for servo_id, value in data.items():
        group.addParam(servo_id, list(value))
    group.txPacket()
    assert port.sent == [dxl.sync_write_packet(116, 4, data)]


@pytest.mark.parametrize("fast", [False, True])
def test_sync_read_is_byte_identical_to_the_sdk(fast: bool) -> None:
    port = CapturePort()
    group = GroupSyncRead(port, PacketHandler(2.0), 128, 8)
    for servo_id in QUTEE_IDS:
        group.addParam(servo_id)
    (group.fastSyncReadTxPacket if fast else group.txPacket)()
    build = dxl.fast_sync_read_packet if fast else dxl.sync_read_packet
    assert port.sent == [build(128, 8, QUTEE_IDS)]


def test_read_write_and_reboot_are_byte_identical_to_the_sdk() -> None:
    handler = PacketHandler(2.0)
    sent = []
    for call in (lambda port: handler.readTx(port, 12, 132, 4),
                 lambda port: handler.write4ByteTxOnly(port, 13, 116, 3071),
                 lambda port: handler.reboot(port, 21)):  # fmt: skip
        port = CapturePort()  # a fresh port each: the SDK leaves one busy after a read
        call(port)
        sent += port.sent
    assert sent == [
        dxl.read_packet(12, 132, 4),
        dxl.write_packet(13, 116, (3071).to_bytes(4, "little")),
        dxl.reboot_packet(21),
    ]


def test_stuffing_round_trips_through_a_status_packet() -> None:
    params = bytes([0xFF, 0xFF, 0xFD, 0x01, 0xFF, 0xFF, 0xFD])
    packet = dxl.status_packet(11, 0, params)
    assert packet.count(b"\xff\xff\xfd\xfd") == 2  # stuffed on the wire
    assert int.from_bytes(packet[5:7], "little") == 1 + 1 + len(params) + 2 + 2  # and counted
    assert dxl.parse_status(packet).params == params


def test_instruction_stuffing_matches_the_sdks_own_add_stuffing() -> None:
    handler = PacketHandler(2.0)
    packet = dxl.write_packet(13, 116, bytes([0xFF, 0xFF, 0xFD, 0x00]))
    unstuffed = [0, 0, 0, 0, 13, 9, 0, 3, 116, 0, 0xFF, 0xFF, 0xFD, 0x00, 0, 0]
    assert bytes(handler.addStuffing(unstuffed)[4:-2]) == packet[4:-2]


def test_parse_errors_say_why() -> None:
    good = dxl.status_packet(11, 0, b"\x01\x02")
    with pytest.raises(dxl.BadHeaderError, match="bad header"):
        dxl.parse_status(b"\x00" + good[1:])
    with pytest.raises(dxl.BadCrcError, match="bad CRC"):
        dxl.parse_status(good[:-1] + bytes([good[-1] ^ 1]))
    with pytest.raises(dxl.BadLengthError, match="length field says"):
        dxl.parse_status(good[:-3] + good[-2:])
    with pytest.raises(dxl.BadLengthError, match="at least 11"):
        dxl.parse_status(good[:6])
    with pytest.raises(dxl.StatusError, match="servo 11: data range error"):
        dxl.parse_status(dxl.status_packet(11, 4))
    alert = dxl.status_packet(11, dxl.HARDWARE_ALERT, b"\x20")
    with pytest.raises(dxl.StatusError, match="hardware alert"):
        dxl.parse_status(alert)
    assert dxl.parse_status(alert, allow_alert=True).hardware_alert
    with pytest.raises(dxl.BadHeaderError, match="expected servo 12"):
        dxl.parse_status(good, expected_id=12)


def test_fast_sync_read_replies_parse_and_check_ids_and_length() -> None:
    answers = [(i, 0, bytes([i, 0, 0, 0, 0, 8, 0, 0])) for i in QUTEE_IDS]
    packet = dxl.fast_sync_read_status(answers)
    assert dxl.parse_fast_sync_read(packet, QUTEE_IDS, 8) == {i: d for i, _, d in answers}
    with pytest.raises(dxl.BadLengthError, match="12 servos x 4 bytes"):
        dxl.parse_fast_sync_read(packet, QUTEE_IDS, 4)
    with pytest.raises(dxl.BadHeaderError, match="servo 11 where 12"):
        dxl.parse_fast_sync_read(packet, [12, *QUTEE_IDS[1:]], 8)
    failing = dxl.fast_sync_read_status([(11, 7, bytes(8)), *answers[1:]])
    with pytest.raises(dxl.StatusError, match="servo 11: access error"):
        dxl.parse_fast_sync_read(failing, QUTEE_IDS, 8)


def test_the_crc_matches_the_sdk_on_arbitrary_bytes() -> None:
    import random

    handler = PacketHandler(2.0)
    generator = random.Random(3)
    for _ in range(50):
        data = bytes(generator.randrange(256) for _ in range(generator.randrange(1, 80)))
        assert dxl.crc16(data) == handler.updateCRC(0, list(data), len(data))
