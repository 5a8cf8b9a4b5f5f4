"""`rfqd-rt monitor`, and the operator commands `pause`, `continue`, `stop`."""

from __future__ import annotations

import argparse
import sys

from scheduler.cli.common import (
    CommandError,
    add_client_arguments,
    add_config_arguments,
    client,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "monitor",
        help="live view of a running daemon",
        description="Subscribe to rfqd/<robot>/** and show the daemon's mode, evaluations per "
        "hour, archive, model, pose and safety events, redrawn every second; --json prints "
        "every message as one JSON line instead. Runs until Ctrl-C.",
    )
    add_config_arguments(parser)
    add_client_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print messages as JSON lines")
    parser.add_argument(
        "--list", action="store_true", help="print the robots whose daemons are on the bus, exit"
    )
    parser.add_argument(
        "--all", action="store_true", help="follow every robot on the bus, one line each"
    )
    parser.set_defaults(handler=_command_monitor)
    for command, text in (
        ("pause", "abort the current controller, stand the robot and wait"),
        ("continue", "go on after a pause or a safety halt"),
        ("stop", "abort the current controller, stand the robot and end the run"),
    ):
        sender = commands.add_parser(command, help=text, description=f"Operator command: {text}.")
        add_config_arguments(sender)
        add_client_arguments(sender)
        sender.set_defaults(handler=_command_send)
    # `continue` was `resume`, a word `run --resume` (a crashed run) also used: the old
    # command still works, unlisted.
    old_resume = commands.add_parser("resume", description="Operator command: as continue.")
    add_config_arguments(old_resume)
    add_client_arguments(old_resume)
    old_resume.set_defaults(handler=_command_send)


def _command_monitor(args: argparse.Namespace) -> int:
    import asyncio

    from scheduler.tools.monitor import list_robots, monitor, monitor_all

    bus, robot = client(args)
    if args.list:
        robots = list_robots(bus)
        print("\n".join(robots) if robots else f"no daemon on the bus at {', '.join(bus.connect)}")
        return 0
    if args.all:
        return asyncio.run(monitor_all(bus, out=sys.stdout))
    return asyncio.run(monitor(bus, robot, json_lines=args.json, out=sys.stdout))


def _command_send(args: argparse.Namespace) -> int:
    from scheduler.tools.monitor import send_command

    bus, robot = client(args)
    # On the bus (and in recordings) the un-pause is still called "resume".
    wire = {"continue": "resume"}.get(args.command, args.command)
    try:
        send_command(bus, robot, wire)  # type: ignore[arg-type]
    except LookupError as err:
        raise CommandError(str(err)) from None
    print(f"sent {args.command} to robot {robot}")
    return 0
