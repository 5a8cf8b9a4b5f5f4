"""`rfqd-rt router`: zenoh's router, with TLS and access control."""

from __future__ import annotations

import argparse
import sys

from scheduler.cli.common import (
    add_config_arguments,
    load_config,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "router",
        help="run a zenoh router for daemons, learners and monitors on several machines",
        description="zenoh's own router (router mode) on [router] listen (default "
        "tcp/127.0.0.1:7447), with [bus]'s TLS keys and [router] access_control when set. "
        "Daemons, learners, monitors and bridges then connect to it as clients: --set "
        "bus.mode=client --set 'bus.listen=[]' --set 'bus.connect=[\"tcp/HOST:7447\"]'. "
        "Runs until Ctrl-C.",
    )
    add_config_arguments(parser)
    parser.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT",
        help="endpoint to listen on (repeatable; router.listen), e.g. tls/0.0.0.0:7447",
    )  # fmt: skip
    parser.add_argument("--acl", metavar="FILE", help="zenoh access_control JSON5 file")
    parser.set_defaults(handler=_command_router)


def _command_router(args: argparse.Namespace) -> int:
    import asyncio
    import json

    from scheduler.fleet.router import run_router

    overrides = list(args.overrides)
    if args.listen:
        overrides.append(f"router.listen={json.dumps(args.listen)}")
    if args.acl is not None:
        overrides.append(f"router.access_control={json.dumps(args.acl)}")
    config = load_config(args.config, overrides)
    return asyncio.run(run_router(config.bus, config.router, out=sys.stdout))
