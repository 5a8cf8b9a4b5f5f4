"""`rfqd-rt calibrate`: time the learner's cost model on this machine."""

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
        "calibrate",
        help="measure the learner's cost model on this machine (printed as TOML)",
        description="Time retrainings and slices of imagination of the configured model as "
        "the learner runs them, and print the [learner] keys of the cost model "
        "(train_s_per_sample_epoch, rollout_s_per_call, rollout_s_per_candidate) as TOML, to "
        "paste into a config: in simulation every learner job then costs the simulated time "
        "this machine takes for it (times learner.compute_scale).",
    )
    add_config_arguments(parser)
    parser.add_argument(
        "--repeats", type=int, default=5, metavar="N", help="runs of each measurement (median)"
    )
    parser.set_defaults(handler=_command_calibrate)


def _command_calibrate(args: argparse.Namespace) -> int:
    from scheduler.learner.cost_timing import calibrate

    if args.repeats < 1:
        raise CommandError(f"--repeats {args.repeats}: must be at least 1")
    config = load_config(args.config, args.overrides)
    result = calibrate(config, repeats=args.repeats, out=sys.stderr)
    sys.stdout.write(result.toml(config))
    return 0
