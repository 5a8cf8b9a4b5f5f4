"""``rfqd-rt check-hardware``: what is on the servo bus and the mocap stream, before a run.

Pings every configured servo and prints its model, firmware, hardware-error bits and
joint angle; unless ``dry_run``, turns the torque on, stands the robot and reports how close
every joint got, then turns the torque off again. Then streams ``frames`` mocap frames and
prints their rate, the share that tracked the robot, the latency the source clock
implies, and the last pose. Returns the problems found (empty: ready to run).
"""

from __future__ import annotations

import asyncio
import math
from typing import TextIO

import numpy as np
import zenoh

from drivers.interface import DriverError, MocapFrame
from drivers.qutee_servos import hardware_error_text
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import JOINT_NAMES
from rfqd_rt.pose import yaw_from_quaternion
from scheduler.hardware_run import open_mocap, open_servos

__all__ = ["check_hardware"]


async def _check_servos(config: ExperimentConfig, *, dry_run: bool, out: TextIO) -> list[str]:
    try:
        servos = open_servos(config)
    except DriverError as err:
        return [str(err)]
    try:
        report = await servos.survey()
        print(f"servo bus {config.servos.port} at {config.servos.baudrate} bit/s:", file=out)
        for k, (servo_id, joint) in enumerate(zip(config.servos.ids, JOINT_NAMES, strict=True)):
            if servo_id in report.missing:
                print(f"  id {servo_id:3d} {joint:15s} no answer", file=out)
                continue
            angle = report.positions_rad[k] if report.positions_rad is not None else math.nan
            error = report.hardware_errors[servo_id]
            health = hardware_error_text(error) if error else "ok"
            print(f"  id {servo_id:3d} {joint:15s} model {report.models[servo_id]} firmware "
                  f"{report.firmware[servo_id]} hardware {health}  at {angle:+.3f} rad",
                  file=out)  # fmt: skip
        problems = servos.problems(report)
        if not problems and not dry_run:
            await servos.set_torque(True)
            await servos.stand()
            state = await servos.read_joint_state()
            await servos.set_torque(False)
            worst = float(np.max(np.abs(state.positions_rad - servos.clamp(np.zeros(12)))))
            print(f"  stood (torque on, neutral pose, torque off): worst joint {worst:.3f} rad "
                  f"from neutral", file=out)  # fmt: skip
            if worst > config.servos.stand_tolerance_rad:
                problems.append(f"standing left a joint {worst:.3f} rad from neutral "
                                f"(tolerance {config.servos.stand_tolerance_rad} rad)")  # fmt: skip
        elif dry_run:
            print("  dry run: nothing moved (torque untouched)", file=out)
        return problems
    except DriverError as err:
        return [str(err)]
    finally:
        if dry_run:
            await servos.release()  # not close(): turning the torque off would move it
        else:
            await servos.close()


async def _check_mocap(
    config: ExperimentConfig, zenoh_session: zenoh.Session | None, frames: int, out: TextIO
) -> list[str]:
    try:
        mocap, found = await open_mocap(config, zenoh_session)
    except DriverError as err:
        return [str(err)]
    seen: list[MocapFrame] = []
    timeout_s = 2.0 + 3.0 * frames / config.mocap.rate_hz
    try:
        async with asyncio.timeout(timeout_s):
            async for frame in mocap.frames():
                seen.append(frame)
                if len(seen) >= frames:
                    break
    except TimeoutError:
        pass
    finally:
        await mocap.close()
    print(f"mocap: {found}", file=out)
    if not seen:
        return [f"mocap: no frame within {timeout_s:.1f} s"]
    valid = [f for f in seen if f.valid]
    span = seen[-1].receive_time_s - seen[0].receive_time_s
    rate = (len(seen) - 1) / span if span > 0 else math.nan
    latency = np.median([f.receive_time_s - f.capture_time_s for f in seen]) * 1e3
    print(f"  {len(seen)} frames at {rate:.0f} Hz, {len(valid)} tracked "
          f"({len(valid) / len(seen):.0%}), latency above the fastest frame {latency:.1f} ms",
          file=out)  # fmt: skip
    problems = []
    if valid:
        last = valid[-1]
        x, y, z = last.position_m
        yaw = yaw_from_quaternion(np.array(last.quaternion_xyzw))
        print(f"  last pose: x {x:+.3f} y {y:+.3f} z {z:+.3f} m, yaw {yaw:+.2f} rad", file=out)
    else:
        problems.append(f"mocap: none of {len(seen)} frames tracked rigid body "
                        f"{config.tracker.rigid_body_id}")  # fmt: skip
    if len(seen) < frames:
        problems.append(f"mocap: {len(seen)} of {frames} frames within {timeout_s:.1f} s")
    return problems


async def check_hardware(
    config: ExperimentConfig, *, dry_run: bool, frames: int, out: TextIO,
    zenoh_session: zenoh.Session | None = None,
) -> list[str]:  # fmt: skip
    """Check servos then mocap (module docstring); the problems found, one line each."""
    problems = await _check_servos(config, dry_run=dry_run, out=out)
    problems += await _check_mocap(config, zenoh_session, frames, out)
    return problems
