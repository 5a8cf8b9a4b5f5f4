"""What every command shares: the config arguments, the client arguments, loading the
configuration, durations and speeds, and the one-line user error."""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from rfqd_rt.config import (
    ExperimentConfig,
    parse_config,
)

DEFAULT_CONFIG = Path("config.toml")


class CommandError(Exception):
    """A user error with a one-line message; the command exits with status 2."""


def parse_duration_s(text: str) -> float:
    """``90``, ``90s``, ``10m``, ``2h`` or ``1h30m`` -> seconds."""
    match = re.fullmatch(
        r"\s*(?:(\d+(?:\.\d*)?)h)?\s*(?:(\d+(?:\.\d*)?)m)?\s*(?:(\d+(?:\.\d*)?)s?)?\s*", text
    )
    if not text.strip() or match is None or not any(match.groups()):
        raise argparse.ArgumentTypeError(
            f"invalid duration {text!r}: use seconds or units, e.g. 90, 90s, 10m, 2h, 1h30m"
        )
    hours, minutes, seconds = (float(g) if g else 0.0 for g in match.groups())
    return hours * 3600 + minutes * 60 + seconds


def parse_speed(text: str) -> float:
    """``max`` (as fast as possible) or a positive number of simulated seconds per second."""
    if text.strip().lower() in {"max", "inf"}:
        return math.inf
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value > 0 or math.isnan(value):
        raise argparse.ArgumentTypeError(f"invalid speed {text!r}: use 'max' or a number > 0")
    return value


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"experiment configuration (TOML; default: ./{DEFAULT_CONFIG}, "
        "else the built-in paper values)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config key, value in TOML syntax (repeatable), "
        "e.g. --set zones.beta_m=0.2",
    )


def add_client_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--name",
        metavar="NAME",
        help="the daemon's run.name: whose rfqd/<name>/ keys to use (default: run.name)",
    )
    # The old spelling, kept working: `run --robot` is the robot's kind (sim, qutee), so a
    # client's `--robot NAME` read as the same key and was not.
    parser.add_argument("--robot", dest="old_robot_name", help=argparse.SUPPRESS)
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint of the daemon (repeatable; default: its bus.listen in the config), "
        "e.g. tcp/127.0.0.1:7447",
    )


def load_config(path: Path | None, overrides: Sequence[str]) -> ExperimentConfig:
    """Read ``path`` (or ./config.toml, or the built-in defaults) and apply ``overrides``."""
    if path is None:
        if DEFAULT_CONFIG.is_file():
            path = DEFAULT_CONFIG
        else:
            print(f"rfqd-rt: no ./{DEFAULT_CONFIG}: using the built-in defaults", file=sys.stderr)
            return parse_config("", overrides)
    return parse_config(read_text(path, "config"), overrides, source=str(path))


def read_text(path: Path, what: str) -> str:
    """``path``'s text, or a one-line error naming ``what`` it is and why it cannot be read
    (missing, a folder, unreadable, not UTF-8)."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise CommandError(f"{what} {path}: not UTF-8 text (byte {err.start})") from None
    except OSError as err:
        raise CommandError(f"cannot read {what} {path}: {err.strerror}") from None


def daemon_name(args: argparse.Namespace) -> str | None:
    """``--name``, or the old ``--robot NAME`` with a note to stderr."""
    if args.old_robot_name is not None and args.name is None:
        print(f"rfqd-rt: note: --robot NAME is now --name NAME ({args.command})", file=sys.stderr)
        return args.old_robot_name
    return args.name


def client(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from scheduler.tools.monitor import client_bus_config

    config = load_config(args.config, args.overrides)
    robot = daemon_name(args) or config.run.name
    return client_bus_config(config.bus, args.connect), robot
