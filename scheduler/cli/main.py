"""The ``rfqd-rt`` command line: one module per command, each declaring its arguments
(``add_parser``) and the handler it runs; this module puts them together and turns a user's
error into one line and exit status 2.

``rfqd-rt --help`` imports no torch, zenoh or pybullet: each handler imports its module when
it runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from drivers.errors import DriverError
from rfqd_rt.config import ConfigError
from scheduler.cli import (
    calibrate,
    check_hardware,
    config,
    experiment,
    fleet,
    foxglove,
    learner,
    monitor,
    navigate,
    replay,
    report,
    router,
    run,
)
from scheduler.cli.common import CommandError, parse_duration_s, parse_speed
from scheduler.runtime.errors import StartupError

__all__ = ["build_parser", "main", "parse_duration_s", "parse_speed"]

# In the order `rfqd-rt --help` lists them.
COMMANDS = (
    run, monitor, replay, report, navigate, check_hardware, learner, calibrate, foxglove,
    router, fleet, experiment, config,
)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    """The ``rfqd-rt`` parser with every command's."""
    parser = argparse.ArgumentParser(
        prog="rfqd-rt",
        description="Reset-Free Quality-Diversity on the Qutee quadruped (simulated by default).",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; 0 on success, 2 on a user's error (one line), 130 on Ctrl-C."""
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except (ConfigError, CommandError, StartupError, DriverError) as err:
        print(f"rfqd-rt: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a folder or file the command was given, refused by the system
        where = f"{err.filename}: " if err.filename else ""
        print(f"rfqd-rt: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rfqd-rt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
