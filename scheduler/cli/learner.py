"""`rfqd-rt learner`: the learner node on its own."""

from __future__ import annotations

import argparse
from pathlib import Path

from rfqd_rt.config import parse_config
from scheduler.cli.common import (
    CommandError,
    add_client_arguments,
    add_config_arguments,
    client,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "learner",
        help="run the learner node (training and imagination) for a daemon on the bus",
        description="The learner node on its own: trains the ensemble and runs QD in "
        "imagination for the daemon named --name, found on the bus (--connect: where the "
        'daemon listens, or a zenoh router). Start the daemon with learner.mode = "remote" '
        "(--set learner.mode=remote) so that it uses this one instead of spawning its own. "
        "The daemon's sync brings the experiment's configuration; --set may only change "
        "where the learner computes (model.device, model.threads). Runs until Ctrl-C; a "
        "daemon that loses it goes on with its last model and takes it back when it returns.",
    )
    add_config_arguments(parser)
    add_client_arguments(parser)
    parser.add_argument(
        "--fleet",
        metavar="NAME",
        help="serve a fleet: every robot of --robots with one model and one shared archive "
        "(published on rfqd/<NAME>/fleet/archive); each daemon runs with learner.mode=remote",
    )
    parser.add_argument(
        "--robots", nargs="+", default=[], metavar="NAME", help="the fleet's robots' run.name"
    )
    parser.add_argument(
        "--key-file", type=Path, metavar="FILE",
        help="sign results with this shared key (64 hex digits; the daemon's learner.key_file)",
    )  # fmt: skip
    parser.add_argument(
        "--write-key", type=Path, metavar="FILE",
        help="write a new key to FILE (readable by its owner only) and exit",
    )  # fmt: skip
    parser.set_defaults(handler=_command_learner)


def _command_learner(args: argparse.Namespace) -> int:
    from scheduler.learner.node import LOCAL_KEYS, run_learner_process

    if args.write_key is not None:
        from scheduler.protocol.auth import write_key

        if args.write_key.exists():
            raise CommandError(f"--write-key {args.write_key}: exists (a key is not replaced)")
        write_key(args.write_key)
        print(f"wrote a learner key to {args.write_key}: give it to the daemon "
              "(learner.key_file) and the learner (--key-file)")  # fmt: skip
        return 0
    for override in args.overrides:
        name = override.partition("=")[0].strip()
        if name not in LOCAL_KEYS:
            raise CommandError(
                f"--set {name}: a learner takes the experiment's keys from its daemon; it may "
                f"set only {', '.join(LOCAL_KEYS)}"
            )
    device = parse_config("", args.overrides).model.device  # checked as every key is
    if device != "cpu":
        from rfqd_rt.model import device_problem

        problem = device_problem(device)
        if problem is not None:
            raise CommandError(problem)
    if (args.fleet is None) != (not args.robots):
        raise CommandError("--fleet NAME and --robots NAME... go together (a fleet's learner)")
    if args.fleet is not None:
        _check_fleet_names(args.fleet, args.robots)
    key = None
    if args.key_file is not None:
        from scheduler.protocol.auth import load_key

        try:
            key = load_key(args.key_file)
        except ValueError as err:
            raise CommandError(str(err)) from None
    bus, robot = client(argparse.Namespace(**{**vars(args), "overrides": []}))
    return run_learner_process(
        robot, bus, args.overrides, fleet=args.fleet, fleet_robots=args.robots, key=key
    )


def _check_fleet_names(fleet: str, robots: list[str]) -> None:
    from rfqd_rt.config_runtime import is_bus_name

    if len(set(robots)) != len(robots):
        raise CommandError(f"--robots {' '.join(robots)}: a robot is named twice")
    if fleet in robots:
        raise CommandError(f"--fleet {fleet}: also a robot's name; the fleet's keys need their own")
    for name in [fleet, *robots]:
        if not is_bus_name(name):
            raise CommandError(f"{name!r}: a name on the bus must be letters, digits, - or _")
