"""The ``rfqd-rt`` command line.

Commands:
    rfqd-rt run      execute controllers on the robot (simulated by default)
    rfqd-rt config   print the resolved configuration as TOML

Every command takes ``--config PATH`` (default ``./config.toml``) and ``--set section.key=value``
(repeatable) to override single keys; ``run`` also has shortcuts for the keys changed most.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import tomli_w

from rfqd_rt.config import ConfigError, ExperimentConfig, config_to_mapping, parse_config

__all__ = ["main"]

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


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rfqd-rt",
        description="Reset-Free Quality-Diversity on the Qutee quadruped (simulated by default).",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = commands.add_parser(
        "run",
        help="execute controllers on the robot, reset-free",
        description="Execute controllers back to back on the robot, reset-free, printing one "
        "line per execution (descriptor, fitness, position). Stops at the evaluation or time "
        "budget, on a fall, or when the robot leaves the recovery zone.",
    )
    _add_config_arguments(run)
    run.add_argument(
        "--variant", help="algorithm (run.variant): rfqd, no-da, no-recovery, map-elites, random"
    )
    run.add_argument("--robot", help="robot (run.robot): sim")
    run.add_argument("--seed", type=int, help="seed of every random generator (run.seed)")
    run.add_argument(
        "--evaluations", type=int, metavar="N", help="stop after N executions (run.evaluations)"
    )
    run.add_argument(
        "--duration",
        type=parse_duration_s,
        metavar="D",
        help="stop after this much run time, e.g. 600, 10m, 2h (run.duration_s)",
    )
    run.add_argument(
        "--speed",
        type=parse_speed,
        metavar="X",
        help="simulation pace: 1 as on hardware, N times faster, or max (run.speed)",
    )

    show = commands.add_parser(
        "config",
        help="print the resolved configuration",
        description="Print the configuration after --config and --set, as TOML.",
    )
    _add_config_arguments(show)
    return parser


def load_config(path: Path | None, overrides: Sequence[str]) -> ExperimentConfig:
    """Read ``path`` (or ./config.toml, or the built-in defaults) and apply ``overrides``."""
    if path is None:
        if DEFAULT_CONFIG.is_file():
            path = DEFAULT_CONFIG
        else:
            print(f"rfqd-rt: no ./{DEFAULT_CONFIG}: using the built-in defaults", file=sys.stderr)
            return parse_config("", overrides)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise CommandError(f"cannot read config {path}: {err.strerror}") from None
    return parse_config(text, overrides, source=str(path))


def _run_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    flags = {
        "variant": "run.variant",
        "robot": "run.robot",
        "seed": "run.seed",
        "evaluations": "run.evaluations",
        "duration": "run.duration_s",
        "speed": "run.speed",
    }
    return [(key, getattr(args, a)) for a, key in flags.items() if getattr(args, a) is not None]


def _command_run(args: argparse.Namespace) -> int:
    from scheduler.simulated_run import run_simulated_session

    config = load_config(args.config, [*args.overrides, *_run_overrides(args)])
    wall_start = time.perf_counter()
    summary = run_simulated_session(config, out=sys.stdout)
    wall = time.perf_counter() - wall_start
    ratio = summary.simulated_s / wall if wall > 0 else math.inf
    print(
        f"stopped after {summary.evaluations} evaluations: {summary.stop_reason} "
        f"({summary.simulated_s:.1f} s simulated in {wall:.1f} s, {ratio:.0f}x real time)"
    )
    return 0


def _command_config(args: argparse.Namespace) -> int:
    config = load_config(args.config, args.overrides)
    sys.stdout.write(tomli_w.dumps(config_to_mapping(config)))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            return _command_run(args)
        return _command_config(args)
    except (ConfigError, CommandError) as err:
        print(f"rfqd-rt: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rfqd-rt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
