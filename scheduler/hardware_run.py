"""A session on the real Qutee: the Dynamixel servos and the motion capture of ``[servos]``
and ``[tracker]``, on a standard asyncio loop (wall-clock time); the rest is
:mod:`scheduler.session_wiring`.

Startup refuses, in one line (:class:`~drivers.interface.DriverError`), a serial port that
will not open, a bus that is not the configured Qutee (missing ids, wrong models, hardware
errors) or a mocap source that does not answer; nothing moves before both are up. On the
way out, whatever happened, the mocap is closed and the servos' torque is turned off.
"""

from __future__ import annotations

import asyncio
from contextlib import AsyncExitStack

import zenoh

from drivers.dynamixel_bus import DynamixelBus
from drivers.interface import DriverError
from drivers.mocap_stream import ThreadFedMocap
from drivers.natnet_mocap import NatNetMocap
from drivers.qutee_servos import QuteeServos
from drivers.zenoh_mocap import ZenohMocap
from rfqd_rt.config import ExperimentConfig
from scheduler.episode import SessionSummary
from scheduler.session_wiring import SessionOptions, session_main

__all__ = ["open_mocap", "open_servos", "run_hardware_session"]


def open_servos(config: ExperimentConfig) -> QuteeServos:
    """The servo driver on ``servos.port`` (not started: see :meth:`QuteeServos.start`)."""
    s = config.servos
    bus = DynamixelBus.open(s.port, s.baudrate, timeout_s=s.timeout_ms / 1e3, retries=s.retries)
    return QuteeServos(bus, s, config.robot)


async def open_mocap(
    config: ExperimentConfig, zenoh_session: zenoh.Session | None
) -> tuple[ThreadFedMocap, str]:
    """The started mocap source of ``tracker.source`` and what it found."""
    loop = asyncio.get_running_loop()
    t = config.tracker
    if t.source == "zenoh":
        if zenoh_session is None:
            raise DriverError("tracker.source = 'zenoh' needs the daemon's zenoh session")
        mocap: ThreadFedMocap = ZenohMocap(
            zenoh_session, f"rfqd/{config.run.name}/{t.zenoh_key}", loop
        )
    else:
        mocap = NatNetMocap(t, loop)
    try:
        found = await mocap.start()
    except BaseException:
        await mocap.close()
        raise
    return mocap, found


def run_hardware_session(config: ExperimentConfig, options: SessionOptions) -> SessionSummary:
    """Run one session of ``config`` on the real robot (module docstring); ``options``: how
    it is watched and recorded."""
    out, log_json, zenoh_session = options.out, options.log_json, options.zenoh_session

    async def run() -> SessionSummary:
        async with AsyncExitStack() as stack:
            servos = open_servos(config)
            # A bus that is not this Qutee is left untouched; once it is, torque goes off
            # on the way out, whatever happens.
            stack.push_async_callback(servos.release)
            report = await servos.start()
            stack.push_async_callback(servos.close)
            mocap, found = await open_mocap(config, zenoh_session)
            stack.push_async_callback(mocap.close)
            if out is not None and not log_json:
                print(f"servos: {len(report.models)} XL330 on {config.servos.port}; "
                      f"mocap: {found}", file=out, flush=True)  # fmt: skip
            main, cleanup = session_main(config, servos, mocap, options)
            stack.callback(cleanup)
            return await main()

    return asyncio.run(run())
