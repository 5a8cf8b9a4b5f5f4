"""OptiTrack Motive's NatNet stream as a :class:`~drivers.interface.MocapSource`.

The `natnet` package (PyPI, MIT; NatNet 2.x to 4.1 frames, unicast and multicast) does the
sockets and the parsing on its own threads; this module picks the configured rigid body
out of each frame, converts Motive's axes if it streams Y-up (``tracker.up_axis``), and
hands frames to the loop (:class:`~drivers.mocap_stream.ThreadFedMocap`), stamped with the
loop's receive time and the capture time mapped from Motive's frame time stamp
(:class:`~drivers.mocap_stream.SourceClock`). A frame without the body, or with the body
untracked (NatNet's tracking-valid flag off, or a zero pose), is passed as a dropout
(``valid=False``); the estimator and the watchdog decide what that means.
"""

from __future__ import annotations

import asyncio
import math

import natnet
import numpy as np

from drivers.interface import DriverError
from drivers.mocap_stream import ThreadFedMocap
from rfqd_rt.config import TrackerConfig
from rfqd_rt.pose import quaternion_multiply

__all__ = ["NatNetMocap", "y_up_to_z_up"]

# Motive's Y-up world to a Z-up one: +90 degrees about x (y becomes z, z becomes -y).
_Y_UP_TO_Z_UP = np.array([math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)])
_Z_UP_TO_Y_UP = _Y_UP_TO_Z_UP * np.array([-1.0, -1.0, -1.0, 1.0])


def y_up_to_z_up(
    position_m: tuple[float, float, float], quaternion_xyzw: tuple[float, float, float, float]
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """A Y-up pose (Motive's default) in Z-up axes, world and body axes relabelled alike."""
    x, y, z = position_m
    q = quaternion_multiply(
        quaternion_multiply(_Y_UP_TO_Z_UP, np.asarray(quaternion_xyzw)), _Z_UP_TO_Y_UP
    )
    return (x, -z, y), tuple(float(v) for v in q)  # type: ignore[return-value]


class NatNetMocap(ThreadFedMocap):
    """The rigid body ``tracker.rigid_body_id`` from a NatNet server (module docstring)."""

    def __init__(self, config: TrackerConfig, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__(loop)
        self.config = config
        self._client = natnet.NatNetClient(
            server_ip_address=config.server_address, local_ip_address=config.local_address,
            multicast_address=config.multicast_address, command_port=config.command_port,
            data_port=config.data_port, use_multicast=config.multicast,
        )  # fmt: skip
        self._client.on_data_frame_received_event.handlers.append(self._on_frame)
        self.server: str = ""

    def _connect(self) -> None:
        try:
            self._client.connect(timeout=self.config.connect_timeout_s)
        except TimeoutError:
            c = self.config
            raise DriverError(
                f"no NatNet server answered at {c.server_address}:{c.command_port} within "
                f"{c.connect_timeout_s:g} s ({'multicast' if c.multicast else 'unicast'}, "
                f"local {c.local_address}): is Motive streaming to this interface?"
            ) from None
        except OSError as err:
            raise DriverError(
                f"NatNet: cannot open sockets on {self.config.local_address}: {err}"
            ) from None
        info = self._client.server_info
        self.server = (
            f"{info.application_name} {info.server_version}, NatNet {info.nat_net_protocol_version}"
        )
        self._client.run_async()

    async def start(self) -> str:
        """Connect (blocking work on a thread) and start receiving; returns the server's name."""
        await asyncio.get_running_loop().run_in_executor(None, self._connect)
        return self.server

    def _on_frame(self, frame: natnet.DataFrame) -> None:  # natnet's receiving thread
        body = next(
            (b for b in frame.rigid_bodies or () if b.id_num == self.config.rigid_body_id), None
        )
        source_s = frame.suffix.timestamp if frame.suffix is not None else None
        if body is None:
            self.push(source_s, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), False)
            return
        position, quaternion = tuple(body.pos), tuple(body.rot)
        valid = (
            body.tracking_valid is not False
            and any(position)
            and all(math.isfinite(v) for v in (*position, *quaternion))
        )
        if valid and self.config.up_axis == "y":
            position, quaternion = y_up_to_z_up(position, quaternion)
        self.push(source_s, position, quaternion, bool(valid))

    async def close(self) -> None:
        await asyncio.get_running_loop().run_in_executor(None, self._client.shutdown)
