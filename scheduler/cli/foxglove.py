"""`rfqd-rt foxglove`: a daemon's bus served to Foxglove, or the layout."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scheduler.cli.common import (
    CommandError,
    add_client_arguments,
    add_config_arguments,
    client,
    load_config,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "foxglove",
        help="serve a daemon's bus to Foxglove (a bridge process), or write the layout",
        description="A bridge on its own: subscribe to rfqd/<robot>/** of a daemon (or of "
        "rfqd-rt replay) found at --connect, on this or another machine, and serve it to "
        "Foxglove over the Foxglove WebSocket protocol ([foxglove] host and port, default "
        "ws://127.0.0.1:8765): the robot's URDF moved by its pose and joints, the zones, the "
        "trail of the last executions, the archive, safety events as a log. The daemon is not "
        "touched (it can serve the same itself: foxglove.enabled). Runs until Ctrl-C. "
        "--layout FILE writes the Foxglove layout for --name instead (import it in Foxglove: "
        "Layouts -> Import from file).",
    )
    add_config_arguments(parser)
    add_client_arguments(parser)
    parser.add_argument("--host", help="address to serve on (foxglove.host)")
    parser.add_argument("--port", type=int, help="TCP port to serve on, 0 for any (foxglove.port)")
    parser.add_argument(
        "--layout", type=Path, metavar="FILE", help="write the layout JSON to FILE and exit"
    )
    parser.set_defaults(handler=_command_foxglove)


def _command_foxglove(args: argparse.Namespace) -> int:
    import asyncio

    overrides = list(args.overrides)
    if args.host is not None:
        overrides.append(f"foxglove.host={args.host}")
    if args.port is not None:
        overrides.append(f"foxglove.port={args.port}")
    bus, robot = client(argparse.Namespace(**{**vars(args), "overrides": overrides}))
    if args.layout is not None:
        from scheduler.foxglove.layout import layout_json

        try:
            args.layout.write_text(layout_json(robot), encoding="utf-8")
        except OSError as err:
            raise CommandError(f"--layout {args.layout}: {err.strerror}") from None
        print(f"wrote the Foxglove layout of robot {robot} to {args.layout}")
        return 0
    from scheduler.foxglove.live import run_bridge

    config = load_config(args.config, overrides)
    return asyncio.run(run_bridge(bus, robot, config.foxglove, out=sys.stdout))
