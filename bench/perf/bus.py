"""How fast can the servo bus go? One control tick of the real Qutee on the Dynamixel bus.

A control tick is one sync write of the 12 goal positions (4 bytes each) and one sync
read of present velocity and position (8 bytes each) of the 12 servos. Prints:

(a) the wire time of a tick from the packet sizes (our codec's), at 1 and 3 Mbit/s
    (10 bits per byte on the wire: start, 8 data, stop), for fast sync read (one reply
    packet) and plain sync read (12 replies), plus the servos' return delay
    (``servos.return_delay_us`` per reply, default 0);
(b) the measured round trip of a tick through :class:`drivers.qutee_servos.QuteeServos`
    (I/O thread, codec, pyserial) against the simulated servo bus on a pty, median and p99
    of ``--ticks`` (default 500): the host's share of a tick (a pty moves bytes at memory
    speed, not at the baud rate; the simulated servos answer from a Python thread on the
    same cores, so this overstates the host's share);
(c) the highest control rate the bus allows: 1 / (wire time + host time + USB latency),
    with the U2D2's USB latency at 1 ms per read (the FTDI latency timer set to 1 ms, as
    it must be: Linux's default is 16 ms).

    python -m bench.perf.bus [--ticks 500]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import time

import numpy as np

from drivers import dynamixel_protocol as dxl
from drivers.dynamixel_bus import DynamixelBus
from drivers.qutee_servos import QuteeServos
from drivers.simulated_servo_bus import XL330, SimulatedServoBus
from rfqd_rt.config import QUTEE_SERVO_IDS, parse_config

IDS = list(QUTEE_SERVO_IDS)
USB_LATENCY_S = 1e-3
BITS_PER_BYTE = 10


def tick_bytes(fast: bool) -> tuple[int, int, int, int]:
    """(sync write, read request, reply bytes, reply packets) of one tick."""
    write = len(dxl.sync_write_packet(XL330.GOAL_POSITION, 4, dict.fromkeys(IDS, bytes(4))))
    if fast:
        request = len(dxl.fast_sync_read_packet(XL330.PRESENT_VELOCITY, 8, IDS))
        reply = len(dxl.fast_sync_read_status([(i, 0, bytes(8)) for i in IDS]))
        return write, request, reply, 1
    request = len(dxl.sync_read_packet(XL330.PRESENT_VELOCITY, 8, IDS))
    reply = sum(len(dxl.status_packet(i, 0, bytes(8))) for i in IDS)
    return write, request, reply, len(IDS)


def wire_time_s(fast: bool, baud: int, return_delay_us: int) -> float:
    write, request, reply, packets = tick_bytes(fast)
    replies = 1 if fast else packets
    return (write + request + reply) * BITS_PER_BYTE / baud + replies * return_delay_us * 1e-6


def measure_host_s(ticks: int, fast: bool) -> list[float]:
    with SimulatedServoBus(IDS) as sim:
        config = parse_config(
            "", [f"servos.port='{sim.port}'", f"servos.fast_sync_read={str(fast).lower()}"]
        )
        bus = DynamixelBus.open(sim.port, config.servos.baudrate, timeout_s=0.05)
        servos = QuteeServos(bus, config.servos, config.robot)

        async def run() -> list[float]:
            await servos.set_torque(True)
            targets = np.zeros(12)
            times = []
            for k in range(ticks):
                targets[:] = 0.2 * np.sin(0.05 * k)
                start = time.perf_counter()
                await servos.send_joint_targets(targets)
                await servos.read_joint_state()
                times.append(time.perf_counter() - start)
            await servos.close()
            return times

        return asyncio.run(run())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=500)
    parser.add_argument("--return-delay-us", type=int, default=0)
    args = parser.parse_args()
    delay = args.return_delay_us
    print("(a) one control tick on the wire (sync write 12 x 4 B + sync read 12 x 8 B)")
    for fast in (True, False):
        write, request, reply, packets = tick_bytes(fast)
        name = "fast sync read" if fast else "sync read     "
        line = f"    {name}: {write} + {request} + {reply} bytes ({packets} reply packet(s))"
        for baud in (1_000_000, 3_000_000):
            line += f"  {baud / 1e6:.0f} Mbit/s: {wire_time_s(fast, baud, delay) * 1e3:.3f} ms"
        print(line + f"  (return delay {delay} us per reply)")
    print(f"(b) measured tick through QuteeServos on the pty, {args.ticks} ticks")
    host = {}
    for fast in (True, False):
        times = measure_host_s(args.ticks, fast)
        host[fast] = statistics.median(times)
        p99 = float(np.percentile(times, 99))
        print(f"    {'fast sync read' if fast else 'sync read     '}: median "
              f"{host[fast] * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms")  # fmt: skip
    print(
        f"(c) highest control rate = 1 / (wire + host + {USB_LATENCY_S * 1e3:.0f} ms USB latency)"
    )
    for fast in (True, False):
        for baud in (1_000_000, 3_000_000):
            wire = wire_time_s(fast, baud, delay)
            total = wire + host[fast] + USB_LATENCY_S
            name = "fast sync read" if fast else "sync read     "
            share = total * 50
            print(f"    {name} at {baud / 1e6:.0f} Mbit/s: {1 / total:.0f} Hz (bus alone "
                  f"{1 / wire:.0f} Hz); at 50 Hz a tick takes {share:.0%} of a period")  # fmt: skip


if __name__ == "__main__":
    main()
