"""`rfqd-rt report`: a run's figures and summary."""

from __future__ import annotations

import argparse
from pathlib import Path

from scheduler.cli.common import (
    CommandError,
)


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "report",
        help="figures and a summary of recorded runs",
        description="Draw a run's archive, trace, progress, model, evaluation rate and safety "
        "timeline as PNGs into <run>/report/ with summary.txt (printed too); with --compare, "
        "overlay the runs' coverage, QD score and max fitness into one compare.png.",
    )
    parser.add_argument("runs", type=Path, nargs="+", metavar="RUN_DIR", help="run folders")
    parser.add_argument(
        "--compare", action="store_true", help="overlay the runs into one compare.png"
    )
    parser.add_argument(
        "--out", type=Path, metavar="DIR",
        help="where to write (default: each run's report/; with --compare, the first run's)",
    )  # fmt: skip
    parser.set_defaults(handler=_command_report)


def _command_report(args: argparse.Namespace) -> int:
    from replay.report import write_comparison, write_report
    from replay.run_data import load_run

    try:
        runs = [load_run(path) for path in args.runs]
    except FileNotFoundError as err:
        raise CommandError(str(err)) from None
    if args.compare:
        if len(runs) < 2:
            raise CommandError("--compare needs at least two run folders")
        out = args.out if args.out is not None else runs[0].directory.report_path
        path = write_comparison(runs, out / "compare.png")
        print(f"wrote {path}")
        return 0
    if args.out is not None and len(runs) > 1:
        raise CommandError("--out takes one run (each run's report goes to its own folder)")
    for run in runs:
        written = write_report(run, args.out)
        print((written[-1]).read_text(encoding="utf-8"), end="")
        print(f"wrote {len(written)} files to {written[0].parent}")
    return 0
