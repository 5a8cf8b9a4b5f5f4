"""`rfqd-rt fleet`: several simulated robots learning one repertoire."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from rfqd_rt.config import (
    RunConfig,
)
from rfqd_rt.config_schema import choices_of
from scheduler.cli.common import (
    CommandError,
    add_config_arguments,
    load_config,
    parse_duration_s,
    parse_speed,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "fleet",
        help="several simulated robots learning one repertoire (router, learner, N daemons)",
        description="Start a zenoh router on --listen, one fleet learner (one model of every "
        "robot's transitions, one shared archive it judges every execution into) and N "
        "simulated daemons <name>-1 .. <name>-N (seeds --seed, --seed + 1, ...), each "
        "reset-free in its own arena with its own zones, watchdog and run folder under "
        "RUN_DIR. Prints one line per robot and one for the shared archive every --every "
        "seconds, writes the shared archive's progress to RUN_DIR/fleet.csv, and stops them "
        "all on Ctrl-C (the robots stand and checkpoint first). A robot that stops does not "
        "stop the others; a learner or router that dies is started again.",
    )
    add_config_arguments(parser)
    parser.add_argument("--robots", type=int, default=2, metavar="N", help="how many (default 2)")
    parser.add_argument(
        "--name", default="fleet", metavar="NAME",
        help="the fleet's name: robots <NAME>-1..N, shared archive on rfqd/<NAME>/fleet/archive",
    )  # fmt: skip
    parser.add_argument(
        "--listen", metavar="ENDPOINT",
        help="the router's endpoint (default: router.listen, tcp/127.0.0.1:7447)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=None, help="robot i's seed is SEED + i - 1")
    parser.add_argument("--evaluations", type=int, metavar="N", help="per robot (run.evaluations)")
    parser.add_argument(
        "--duration", type=parse_duration_s, metavar="D",
        help="per robot, e.g. 10m (run.duration_s)",
    )  # fmt: skip
    parser.add_argument(
        "--speed", type=parse_speed, metavar="X", help="simulation pace (run.speed)"
    )
    parser.add_argument("--variant", metavar="NAME", help="run.variant (default rfqd)")
    parser.add_argument(
        "--schedule", choices=choices_of(RunConfig, "schedule"), help="run.schedule"
    )  # fmt: skip
    parser.add_argument(
        "--run-dir", type=Path, metavar="PATH",
        help="the fleet's folder (default: <recording.root>/<utc time>-fleet<N>)",
    )  # fmt: skip
    parser.add_argument(
        "--resume", type=Path, metavar="RUN_DIR",
        help="continue that fleet: every robot from its checkpoint (budgets may be raised)",
    )  # fmt: skip
    parser.add_argument(
        "--every", type=float, default=10.0, metavar="S",
        help="print the progress lines every S wall-clock seconds (default 10)",
    )  # fmt: skip
    parser.set_defaults(handler=_command_fleet)


def _command_fleet(args: argparse.Namespace) -> int:
    import asyncio
    import datetime

    from rfqd_rt.algorithm import VARIANTS
    from scheduler.fleet.launch import FleetError, FleetPlan, run_fleet

    config = load_config(args.config, args.overrides)  # checked here, once, in one line
    if args.every <= 0:
        raise CommandError(f"--every {args.every}: must be > 0")
    variant = args.variant or config.run.variant
    if variant not in VARIANTS:
        raise CommandError(f"--variant {variant}: must be one of {', '.join(VARIANTS)}")
    if args.resume is None and not VARIANTS[variant].uses_model:
        with_model = ", ".join(n for n, v in VARIANTS.items() if v.uses_model)
        raise CommandError(
            f"--variant {variant}: a fleet shares its model and archive through its learner; "
            f"the variants with one are {with_model}"
        )
    run_args: list[str] = []
    if args.config is not None:
        run_args += ["--config", str(args.config)]
    for override in args.overrides:
        run_args += ["--set", override]
    for flag, value in (("--evaluations", args.evaluations), ("--variant", args.variant),
                        ("--schedule", args.schedule)):  # fmt: skip
        if value is not None:
            run_args += [flag, str(value)]
    if args.duration is not None:
        run_args += ["--duration", repr(args.duration)]
    if args.speed is not None:
        run_args += ["--speed", "max" if math.isinf(args.speed) else repr(args.speed)]
    try:
        if args.resume is not None:
            saved = FleetPlan.load(args.resume)
            # The budgets and pacing given now come after the saved ones: they win.
            plan = FleetPlan(
                robots=saved.robots, name=saved.name, listen=saved.listen, run_dir=saved.run_dir,
                seed=saved.seed, run_args=tuple(_resumable(saved.run_args)) + tuple(run_args),
            )  # fmt: skip
        else:
            stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
            folder = args.run_dir or Path(config.recording.root) / f"{stamp}-fleet{args.robots}"
            listen = args.listen or config.router.listen[0]
            seed = config.run.seed if args.seed is None else args.seed
            plan = FleetPlan(robots=args.robots, name=args.name, listen=listen,
                             run_dir=folder, seed=seed, run_args=tuple(run_args))  # fmt: skip
        return asyncio.run(
            run_fleet(plan, resume=args.resume is not None, every_s=args.every, out=sys.stdout)
        )
    except FleetError as err:
        raise CommandError(str(err)) from None


def _resumable(run_args: Sequence[str]) -> list[str]:
    """A fleet's saved daemon arguments that ``run --resume`` takes: budgets and pacing, not
    ``--variant``, ``--schedule``, ``--config`` or ``--set`` (the recorded config fixes them)."""
    kept, skip = [], False
    for arg in run_args:
        if skip:
            skip = False
        elif arg in ("--variant", "--config", "--schedule", "--set"):
            skip = True
        else:
            kept.append(arg)
    return kept
