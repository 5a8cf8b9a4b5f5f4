"""A minimal NatNet 4.1 server for tests: answers a connect with its server info and
sends frames of rigid bodies, unicast to the client or to a multicast group."""

from __future__ import annotations

import socket
import struct
import threading

NAT_CONNECT, NAT_SERVERINFO, NAT_FRAMEOFDATA, NAT_KEEPALIVE = 0, 1, 7, 10
VERSION = (4, 1, 0, 0)


def server_info_packet() -> bytes:
    body = b"Motive (test)".ljust(256, b"\0") + bytes((3, 1, 0, 0)) + bytes(VERSION)
    return struct.pack("<HH", NAT_SERVERINFO, len(body)) + body


def frame_packet(
    frame: int, bodies: list[tuple[int, tuple, tuple, bool]], timestamp_s: float
) -> bytes:
    """A frame of data with ``(id, position, quaternion_xyzw, tracking_valid)`` bodies."""
    empty = struct.pack("<II", 0, 0)  # count, byte size (NatNet 4.1)
    rigid = b"".join(
        struct.pack("<I3f4ffH", i, *pos, *rot, 0.0005, 1 if valid else 0)
        for i, pos, rot, valid in bodies
    )
    body = struct.pack("<I", frame)
    body += empty  # marker sets
    body += empty  # unlabeled markers
    body += struct.pack("<II", len(bodies), len(rigid)) + rigid
    body += empty * 5  # skeletons, assets, labeled markers, force plates, devices
    body += struct.pack("<IIdQQQH", 0, 0, timestamp_s, 0, 0, 0, 0)
    return struct.pack("<HH", NAT_FRAMEOFDATA, len(body)) + body


class NatNetSender:
    """Serves on 127.0.0.1 ``command_port``; :meth:`send` a frame to the client(s)."""

    def __init__(self, *, multicast_group: str | None = None, data_port: int = 0) -> None:
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command.bind(("127.0.0.1", 0))
        self.command.settimeout(0.05)
        self.command_port = self.command.getsockname()[1]
        self.multicast_group = multicast_group
        self.data_port = data_port
        if multicast_group is not None:
            self.command.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                                    socket.inet_aton("127.0.0.1"))  # fmt: skip
            self.command.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self.clients: list[tuple[str, int]] = []
        self.connected = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, address = self.command.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            (message,) = struct.unpack_from("<H", data)
            if message == NAT_CONNECT:
                if address not in self.clients:
                    self.clients.append(address)
                self.command.sendto(server_info_packet(), address)
                self.connected.set()

    def send(self, packet: bytes) -> None:
        if self.multicast_group is not None:
            self.command.sendto(packet, (self.multicast_group, self.data_port))
        for address in self.clients:  # unicast: frames go where the client spoke from
            if self.multicast_group is None:
                self.command.sendto(packet, address)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.command.close()


class StreamingSender(NatNetSender):
    """A NatNet server streaming one rigid body standing still, at ``rate_hz`` (wall clock:
    this is the outside world a real-robot run talks to)."""

    def __init__(self, *, body_id: int = 1, position=(0.0, 0.0, 0.1), rate_hz: float = 100.0):  # type: ignore[no-untyped-def]
        super().__init__()
        self._body = (body_id, tuple(position), (0.0, 0.0, 0.0, 1.0), True)
        self._period_s = 1.0 / rate_hz
        self._streamer = threading.Thread(target=self._stream, daemon=True)
        self._streamer.start()

    def _stream(self) -> None:
        import time

        frame = 0
        while not self._stop.is_set():
            if self.clients:
                self.send(frame_packet(frame, [self._body], frame * self._period_s))
                frame += 1
            time.sleep(self._period_s)

    def close(self) -> None:
        self._stop.set()
        self._streamer.join(timeout=1.0)
        super().close()
