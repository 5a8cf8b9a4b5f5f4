"""`rfqd-rt run`: the daemon, learning on the robot reset-free."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from rfqd_rt.config import ExperimentConfig, RunConfig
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
        "run",
        help="execute controllers on the robot, reset-free",
        description="The daemon: execute controllers back to back on the robot, reset-free, "
        "printing one line per execution (descriptor, fitness, position) and publishing "
        "everything on the zenoh bus (rfqd-rt monitor shows it). Stops at the evaluation or "
        "time budget, on an operator stop or SIGINT/SIGTERM (a second signal exits at once), "
        "and after a safety stop (fall, leaving the recovery zone, stale mocap) in "
        "simulation; on hardware a safety stop halts until rfqd-rt continue.",
    )
    add_config_arguments(parser)
    # Choices come from the config's declarations (named once there); the loader checks them.
    parser.add_argument(
        "--variant",
        metavar="NAME",
        help=f"algorithm (run.variant): {', '.join(choices_of(RunConfig, 'variant'))}",
    )
    parser.add_argument(
        "--robot",
        metavar="KIND",
        help=f"which robot (run.robot): {', '.join(choices_of(RunConfig, 'robot'))}; "
        "qutee is the real one ([servos], [tracker])",
    )
    parser.add_argument(
        "--name",
        metavar="NAME",
        help="the daemon's name on the bus, rfqd/<name>/ (run.name): what monitor, pause, "
        "continue, stop, learner and foxglove take as --name",
    )
    parser.add_argument("--seed", type=int, help="seed of every random generator (run.seed)")
    parser.add_argument(
        "--evaluations",
        type=int,
        metavar="N",
        help="stop after N real evaluations: executions the watchdog did not preempt "
        "(run.evaluations)",
    )
    parser.add_argument(
        "--duration",
        type=parse_duration_s,
        metavar="D",
        help="stop after this much run time, e.g. 600, 10m, 2h (run.duration_s)",
    )
    parser.add_argument(
        "--run-dir",
        type=Path,
        metavar="PATH",
        help="record the run here (config.toml, run.mcap, checkpoint/, metrics.csv); default: "
        "a new folder <recording.root>/<utc time>-<variant>-s<seed>",
    )
    parser.add_argument(
        "--resume",
        type=Path,
        metavar="RUN_DIR",
        help="continue that run from its last checkpoint, under its recorded config; flags "
        "and --set may change budgets, pacing, bus, watchdog and recording keys (each change "
        "is printed)",
    )
    parser.add_argument(
        "--log",
        choices=("text", "json"),
        default="text",
        help="text: one readable line per execution (default); json: the daemon's events "
        "(episode, archive, model, safety) as JSON lines, for log collectors",
    )
    parser.add_argument(
        "--schedule",
        choices=choices_of(RunConfig, "schedule"),
        help="train while walking, or stand while training as in the paper (run.schedule)",
    )
    parser.add_argument(
        "--speed",
        type=parse_speed,
        metavar="X",
        help="simulation pace: 1 as on hardware, N times faster, or max (run.speed)",
    )
    parser.set_defaults(handler=_command_run)


def _run_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    flags = {
        "variant": "run.variant",
        "robot": "run.robot",
        "name": "run.name",
        "seed": "run.seed",
        "evaluations": "run.evaluations",
        "duration": "run.duration_s",
        "speed": "run.speed",
        "schedule": "run.schedule",
    }
    return [(key, getattr(args, a)) for a, key in flags.items() if getattr(args, a) is not None]


def check_device(config: ExperimentConfig) -> None:
    """Refuse in one line a ``model.device`` this torch cannot use (a model variant's)."""
    from rfqd_rt.algorithm import VARIANTS

    if config.model.device == "cpu" or not VARIANTS[config.run.variant].uses_model:
        return
    from rfqd_rt.model import device_problem

    problem = device_problem(config.model.device)
    if problem is not None:
        raise CommandError(problem)


def _command_run(args: argparse.Namespace) -> int:
    from scheduler.daemon import run_daemon

    overrides = [*args.overrides, *_run_overrides(args)]
    resume = None
    if args.resume is not None:
        from replay.checkpoint import CheckpointError
        from scheduler.resume import plan_resume

        if args.config is not None or args.run_dir is not None:
            raise CommandError(
                "--resume continues a run under its recorded config in its own folder: "
                "drop --config/--run-dir (change keys with flags or --set)"
            )
        try:
            resume = plan_resume(args.resume, overrides)
        except (FileNotFoundError, CheckpointError) as err:
            raise CommandError(f"--resume: {err}") from None
        config = resume.config
    else:
        config = load_config(args.config, overrides)
    check_device(config)
    wall_start = time.perf_counter()
    try:
        summary = run_daemon(
            config, out=sys.stdout, log_json=args.log == "json", run_dir=args.run_dir,
            resume=resume,
        )  # fmt: skip
    except FileExistsError as err:
        raise CommandError(str(err)) from None
    wall = time.perf_counter() - wall_start
    ratio = summary.simulated_s / wall if wall > 0 else math.inf
    preempted = f" (+{summary.preempted} preempted)" if summary.preempted else ""
    if config.run.robot == "sim":
        timing = f"{summary.simulated_s:.1f} s simulated in {wall:.1f} s, {ratio:.0f}x real time"
    else:
        timing = f"{summary.simulated_s:.1f} s on the robot"
    print(f"stopped after {summary.evaluations} evaluations{preempted}: {summary.stop_reason} "
          f"({timing})")  # fmt: skip
    if summary.failure is not None:
        raise CommandError(summary.failure)
    return 0
