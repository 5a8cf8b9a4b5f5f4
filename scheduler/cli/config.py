"""`rfqd-rt config`: the resolved configuration, annotated or as a reference."""

from __future__ import annotations

import argparse
import sys

import tomli_w

from rfqd_rt.config import (
    annotated_config,
    config_to_mapping,
    configuration_reference,
)
from scheduler.cli.common import (
    add_config_arguments,
    load_config,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "config",
        help="print the resolved configuration, or every key with its doc",
        description="Print the configuration after --config and --set, as TOML.",
    )
    add_config_arguments(parser)
    shown = parser.add_mutually_exclusive_group()
    shown.add_argument(
        "--annotated", action="store_true",
        help="every key at its default with its one-line doc (what config.toml is)",
    )  # fmt: skip
    shown.add_argument(
        "--reference", action="store_true",
        help="the configuration reference in Markdown (docs/configuration.md)",
    )  # fmt: skip
    parser.set_defaults(handler=_command_config)


def _command_config(args: argparse.Namespace) -> int:
    if args.annotated:
        sys.stdout.write(annotated_config())
        return 0
    if args.reference:
        sys.stdout.write(configuration_reference())
        return 0
    config = load_config(args.config, args.overrides)
    sys.stdout.write(tomli_w.dumps(config_to_mapping(config)))
    return 0
