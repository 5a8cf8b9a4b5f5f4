"""`rfqd-rt check-hardware`: the servos and the mocap before a run."""

from __future__ import annotations

import argparse
import sys

from scheduler.cli.common import (
    CommandError,
    add_config_arguments,
    load_config,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "check-hardware",
        help="ping the servos, read positions, stream a few mocap frames",
        description="Ping every servo of [servos] and print its model, firmware, hardware "
        "errors and joint angle; unless --dry-run, turn the torque on, stand the robot and "
        "turn the torque off again; then stream mocap frames from [tracker] and print their "
        "rate, tracked share, latency and the last pose. Exit status 0 when ready to run, "
        "2 with the problems listed otherwise.",
    )
    add_config_arguments(parser)
    parser.add_argument("--dry-run", action="store_true", help="move nothing (torque untouched)")
    parser.add_argument(
        "--frames", type=int, default=100, metavar="N", help="mocap frames to take (default 100)"
    )
    parser.set_defaults(handler=_command_check_hardware)


def _command_check_hardware(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib

    from scheduler.runtime.bus import open_zenoh
    from scheduler.tools.hardware_check import check_hardware

    config = load_config(args.config, args.overrides)
    if args.frames < 1:
        raise CommandError(f"--frames {args.frames}: must be at least 1")
    with contextlib.ExitStack() as stack:
        session = None
        if config.tracker.source == "zenoh":
            session = stack.enter_context(open_zenoh(config.bus))
        problems = asyncio.run(
            check_hardware(config, dry_run=args.dry_run, frames=args.frames, out=sys.stdout,
                           zenoh_session=session)
        )  # fmt: skip
    if problems:
        for problem in problems:
            print(f"rfqd-rt: problem: {problem}", file=sys.stderr)
        return 2
    print("hardware ready")
    return 0
