"""`rfqd-rt replay`: a recording back onto the bus, or as JSON lines."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scheduler.cli.common import (
    CommandError,
    add_config_arguments,
    load_config,
    parse_speed,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "replay",
        help="republish a recorded run onto the bus (or print it)",
        description="Republish runs/<id>/run.mcap (and the run-<k>.mcap segments of a resumed "
        "run) onto zenoh with its original timing "
        "(divided by --speed), so rfqd-rt monitor or any subscriber sees the run again; "
        "--print dumps the messages as JSON lines instead. A recording whose writer was "
        "killed replays up to its last complete chunk.",
    )
    add_config_arguments(parser)
    parser.add_argument("recording", type=Path, help="a run.mcap, or the run folder holding it")
    parser.add_argument(
        "--speed", type=parse_speed, default=1.0, metavar="X",
        help="1 as recorded (default), N times faster, or max",
    )  # fmt: skip
    parser.add_argument(
        "--topics", nargs="+", default=[], metavar="TOPIC",
        help="only these topics (names below rfqd/<robot>/, e.g. episode state)",
    )  # fmt: skip
    parser.add_argument("--print", action="store_true", help="print JSON lines, do not publish")
    parser.set_defaults(handler=_command_replay)


def _command_replay(args: argparse.Namespace) -> int:
    from scheduler.runtime.bus import open_zenoh
    from scheduler.tools.playback import (
        load_for_replay,
        missing_topics,
        print_recording,
        republish,
        topics_of,
    )

    if args.recording.is_dir():  # a run folder: every segment, in order
        from replay.run_directory import RunDirectory

        paths = RunDirectory(args.recording).segments() or [args.recording / "run.mcap"]
    else:
        paths = [args.recording]
    messages = []
    recorded: set[str] = set()
    for path in paths:
        try:
            recording, chosen = load_for_replay(path, args.topics)
        except (FileNotFoundError, ValueError) as err:
            raise CommandError(str(err)) from None
        recorded |= topics_of(recording)
        if not recording.complete:
            print(f"rfqd-rt: {path} was not finished ({recording.problem or 'no footer'}): "
                  "replaying its complete chunks", file=sys.stderr)  # fmt: skip
        messages.extend(chosen)
    missing = missing_topics(args.topics, recorded)
    if missing is not None:  # a typo replays nothing: say so rather than send nothing
        raise CommandError(missing)
    path = args.recording
    if args.print:
        print_recording(messages, sys.stdout)
        return 0
    config = load_config(args.config, args.overrides)
    with open_zenoh(config.bus) as session:
        sent = republish(session, messages, speed=args.speed)
    print(f"replayed {sent} messages from {path}")
    return 0
