"""drivers.natnet_mocap (against a NatNet sender on loopback), drivers.zenoh_mocap and the
source clock."""

from __future__ import annotations

import asyncio
import json
import math
import socket

import numpy as np
import pytest

from drivers.interface import DriverError, MocapFrame
from drivers.mocap_stream import SourceClock
from drivers.natnet_mocap import NatNetMocap, y_up_to_z_up
from drivers.zenoh_mocap import ZenohMocap
from rfqd_rt.config import parse_config
from rfqd_rt.pose import yaw_from_quaternion
from tests.helpers import free_tcp_endpoint, wait_until_async
from tests.natnet_sender import NatNetSender, frame_packet

IDENTITY = (0.0, 0.0, 0.0, 1.0)


def tracker(*overrides: str):  # type: ignore[no-untyped-def]
    return parse_config("", list(overrides)).tracker


async def take(mocap, n: int) -> list[MocapFrame]:  # type: ignore[no-untyped-def]
    frames: list[MocapFrame] = []

    async def collect() -> None:
        async for frame in mocap.frames():
            frames.append(frame)
            if len(frames) == n:
                return

    await asyncio.wait_for(collect(), timeout=60)  # generous: a loaded machine is slow
    return frames


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_unicast_frames_arrive_with_dropouts_marked() -> None:
    async def main() -> list[MocapFrame]:
        sender = NatNetSender()
        config = tracker(f"tracker.command_port={sender.command_port}", "tracker.rigid_body_id=3")
        mocap = NatNetMocap(config, asyncio.get_running_loop())
        try:
            assert "NatNet 4.1" in await mocap.start()
            other = (4, (1.0, 1.0, 1.0), IDENTITY, True)
            for i in range(4):
                mine = (3, (0.1 * i, 0.2, 0.05), IDENTITY, i != 2)  # frame 2: untracked
                sender.send(frame_packet(i, [mine, other], 100.0 + 0.01 * i))
            sender.send(frame_packet(4, [other], 100.04))  # the body is not in the frame
            return await take(mocap, 5)
        finally:
            await mocap.close()
            sender.close()

    frames = asyncio.run(main())
    assert [f.valid for f in frames] == [True, True, False, True, False]
    assert frames[3].position_m == pytest.approx((0.3, 0.2, 0.05))
    assert all(f.capture_time_s <= f.receive_time_s for f in frames)


def test_multicast_frames_arrive() -> None:
    port = free_udp_port()

    async def main() -> list[MocapFrame]:
        sender = NatNetSender(multicast_group="239.255.42.99", data_port=port)
        mocap = NatNetMocap(
            tracker(f"tracker.command_port={sender.command_port}", f"tracker.data_port={port}",
                    "tracker.multicast=true"), asyncio.get_running_loop(),
        )  # fmt: skip
        try:
            await mocap.start()
            for i in range(3):
                sender.send(frame_packet(i, [(1, (0.5, 0.0, 0.1), IDENTITY, True)], 5.0 + i / 100))
            return await take(mocap, 3)
        finally:
            await mocap.close()
            sender.close()

    try:
        frames = asyncio.run(main())
    except OSError as err:  # no multicast route on this host's loopback
        pytest.skip(f"multicast on loopback unavailable here: {err}")
    assert [f.position_m[0] for f in frames] == pytest.approx([0.5] * 3)


def test_no_server_is_a_clear_driver_error() -> None:
    async def main() -> None:
        mocap = NatNetMocap(
            tracker(f"tracker.command_port={free_udp_port()}", "tracker.connect_timeout_s=0.3"),
            asyncio.get_running_loop(),
        )
        try:
            await mocap.start()
        finally:
            await mocap.close()

    with pytest.raises(
        DriverError, match=r"no NatNet server answered at 127\.0\.0\.1:\d+ within 0\.3 s"
    ):
        asyncio.run(main())


def test_y_up_poses_are_turned_z_up() -> None:
    position, _ = y_up_to_z_up((1.0, 2.0, 3.0), IDENTITY)
    assert position == pytest.approx((1.0, -3.0, 2.0))
    # A turn about Motive's vertical (y) is a turn about z, the same way round.
    theta = 0.7
    about_y = (0.0, math.sin(theta / 2), 0.0, math.cos(theta / 2))
    _, q = y_up_to_z_up((0.0, 0.0, 0.0), about_y)
    assert q == pytest.approx((0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)))
    assert yaw_from_quaternion(np.array(q)) == pytest.approx(theta)


def test_the_source_clock_takes_the_fastest_frame_and_restarts_on_a_jump() -> None:
    clock = SourceClock(reset_after_s=1.0)
    assert clock.capture_time_s(10.0, 110.005) == pytest.approx(110.005)
    assert clock.capture_time_s(10.01, 110.012) == pytest.approx(110.012)  # faster: offset 100.002
    assert clock.capture_time_s(10.02, 110.030) == pytest.approx(110.022)  # slow one: mapped
    assert clock.capture_time_s(0.0, 111.0) == pytest.approx(111.0)  # source restarted


def test_zenoh_poses_arrive_and_malformed_ones_are_counted() -> None:
    from rfqd_rt.config import BusConfig
    from scheduler.runtime.bus import open_zenoh
    from scheduler.tools.monitor import client_bus_config

    endpoint = free_tcp_endpoint()
    server = BusConfig(listen=(endpoint,))

    async def main() -> tuple[list[MocapFrame], int]:
        with (
            open_zenoh(server) as daemon_side,
            open_zenoh(client_bus_config(BusConfig(), [endpoint])) as bridge,
        ):
            mocap = ZenohMocap(daemon_side, "rfqd/qutee/mocap/pose", asyncio.get_running_loop())
            await mocap.start()
            publisher = bridge.declare_publisher("rfqd/qutee/mocap/pose")
            frames: list[MocapFrame] = []
            await wait_until_async(lambda: publisher.matching_status.matching,
                                   "the two sessions meeting")  # fmt: skip
            publisher.put(json.dumps({"time_s": 1.0, "position_m": [0.1, 0.2, 0.05],
                                      "quaternion_xyzw": IDENTITY}))  # fmt: skip
            frames += await take(mocap, 1)
            publisher.put(b"not json")
            publisher.put(json.dumps({"position_m": [0, 0, 0], "quaternion_xyzw": IDENTITY,
                                      "valid": False}))  # fmt: skip
            publisher.put(json.dumps({"time_s": 1.01, "position_m": [0.3, 0.2, 0.05],
                                      "quaternion_xyzw": IDENTITY}))  # fmt: skip
            frames += await take(mocap, 2)
            await mocap.close()
            publisher.undeclare()
            return frames, mocap.malformed

    frames, malformed = asyncio.run(main())
    assert malformed == 1
    assert [f.valid for f in frames] == [True, False, True]
    assert frames[-1].position_m == pytest.approx((0.3, 0.2, 0.05))
