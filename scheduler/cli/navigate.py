"""`rfqd-rt navigate`: a run's repertoire through a maze."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from scheduler.cli.common import (
    CommandError,
    parse_speed,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "navigate",
        help="walk a run's repertoire through a maze (A* and RTE), simulated",
        description="Load the archive of RUN_DIR's checkpoint and walk the simulated Qutee "
        "through a maze: A* on the grid inflated by navigation.robot_radius_m gives the next "
        "waypoint, the controller predicted (by a GP over the archive, corrected by each "
        "action: Reset-free Trial-and-Error) to land nearest it without crossing a wall is "
        "executed. A trial ends at the goal (navigation.goal_tolerance_m), after "
        "navigation.max_actions actions, or when no controller can move. Prints each trial; "
        "writes RUN_DIR/navigation/<id>/ with results.csv, paths.png and each trial's "
        "recording.",
    )
    parser.add_argument("run", type=Path, metavar="RUN_DIR", help="a run folder with a checkpoint")
    parser.add_argument(
        "--maze", type=Path, metavar="FILE", help="maze TOML (default: the shipped one)"
    )
    parser.add_argument("--trials", type=int, default=5, metavar="N", help="trials (default 5)")
    parser.add_argument(
        "--damage", type=int, metavar="LEG", help="damage leg LEG (1-4), as --damage-kind says"
    )
    parser.add_argument(
        "--damage-kind", default="limp", metavar="KIND",
        help="limp: the leg's three servos without force (default); locked: held at their "
        "stand angles whatever they are commanded (a stuck leg)",
    )  # fmt: skip
    parser.add_argument(
        "--no-learning", action="store_true",
        help="use the archive as recorded (navigation.learning = false): no RTE updates",
    )  # fmt: skip
    parser.add_argument(
        "--controllers", type=int, metavar="N",
        help="use N controllers drawn from the archive (compare repertoires of equal size)",
    )  # fmt: skip
    parser.add_argument(
        "--speed", type=parse_speed, metavar="X", help="simulation pace (default: max)"
    )
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
        help="override a key of the run's config, e.g. --set navigation.waypoint_distance_m=0.2",
    )  # fmt: skip
    parser.add_argument(
        "--out", type=Path, metavar="FOLDER",
        help="write results.csv, paths.png and the trials here (a new or empty folder; "
        "default: a new one under RUN_DIR/navigation/)",
    )  # fmt: skip
    parser.set_defaults(handler=_command_navigate)


def _command_navigate(args: argparse.Namespace) -> int:
    from replay.checkpoint import CheckpointError
    from rfqd_rt.maze import MazeError, load_maze
    from rfqd_rt.planning import NoPathError
    from scheduler.fleet.launch import FleetError
    from scheduler.navigation.trials import navigate

    if args.trials < 1:
        raise CommandError(f"--trials {args.trials}: must be at least 1")
    if args.damage is None and args.damage_kind != "limp":
        raise CommandError(f"--damage-kind {args.damage_kind}: needs --damage LEG (1-4)")
    overrides = [*args.overrides, ("run.speed", args.speed if args.speed else math.inf)]
    try:
        maze = load_maze(args.maze)
        results, folder = navigate(
            args.run, maze, trials=args.trials, damage_leg=args.damage,
            damage_kind=args.damage_kind, learning=False if args.no_learning else None,
            overrides=overrides, controllers=args.controllers, out=sys.stdout, folder=args.out,
        )  # fmt: skip
    except (FileNotFoundError, CheckpointError, MazeError, NoPathError, ValueError,
            FleetError) as err:  # fmt: skip
        raise CommandError(str(err)) from None
    reached, fell = sum(r.success for r in results), sum(r.fell for r in results)
    falls = f", {fell} ended in a fall" if fell else ""
    print(f"{reached} of {len(results)} trials reached the goal{falls}; results, paths.png and "
          f"recordings in {folder}")  # fmt: skip
    return 0
