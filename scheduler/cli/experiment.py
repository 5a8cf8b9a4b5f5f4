"""`rfqd-rt experiment`: an experiment file's grid of cells on Dask, and its results."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from scheduler.cli.common import CommandError

EXAMPLE = "experiments/smoke.toml"


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Declare the command's arguments on ``commands``."""
    parser = commands.add_parser(
        "experiment",
        help="run an experiment file's grid of cells (on Dask), or tabulate its results",
        description="An experiment file gives variants (with their --set), seeds, a budget, "
        "mazes and damage cases. `run` runs every cell (a variant and a seed: an rfqd-rt "
        "run, then its mazes) on Dask distributed: a local cluster of processes by default, "
        "a running Dask scheduler with --cluster, or SLURM workers from the file's [cluster]. "
        "Running it again keeps the finished cells and continues the cut ones. `table` "
        "writes the tidy results, the paper's table, the figures and a dated record.",
    )
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    run = actions.add_parser("run", help="run the cells not done yet")
    run.add_argument("file", type=Path, metavar="FILE", help=f"the experiment, e.g. {EXAMPLE}")
    run.add_argument(
        "--out", type=Path, metavar="DIR",
        help="the experiment's folder, shared by every worker (default: runs/<name>)",
    )  # fmt: skip
    run.add_argument(
        "--cluster", metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://HOST:8786 (default: a local cluster)",
    )  # fmt: skip
    run.add_argument(
        "--workers", type=int, metavar="N",
        help="the local cluster's workers (default: one per two cores)",
    )  # fmt: skip
    run.add_argument(
        "--only-seeds", type=int, nargs="+", metavar="S", help="only the cells of these seeds"
    )
    run.add_argument(
        "--progress-s", type=float, default=60.0, metavar="S",
        help="wall seconds between two views of every cell (default 60)",
    )  # fmt: skip
    run.set_defaults(handler=_run)
    table = actions.add_parser("table", help="the results of an experiment's folder")
    table.add_argument("folder", type=Path, metavar="DIR", help="the experiment's folder")
    table.add_argument(
        "--docs", type=Path, metavar="DIR",
        help="also write the dated record there (e.g. docs/results)",
    )  # fmt: skip
    table.add_argument(
        "--readme", type=Path, metavar="FILE",
        help="replace that README's headline table by the record's (with --docs)",
    )  # fmt: skip
    table.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    table.set_defaults(handler=_table)
    check = actions.add_parser("check", help="validate an experiment file, run nothing")
    check.add_argument("file", type=Path, metavar="FILE")
    check.set_defaults(handler=_check)


def _load(path: Path):  # type: ignore[no-untyped-def]
    from scheduler.experiment.spec import ExperimentError, load_experiment

    try:
        return load_experiment(path)
    except ExperimentError as err:
        raise CommandError(str(err)) from None


def _check(args: argparse.Namespace) -> int:
    spec = _load(args.file)
    cells = spec.cells()
    print(f"{args.file}: experiment {spec.name}, {len(spec.variants)} variants x "
          f"{len(spec.seeds)} seeds = {len(cells)} cells")  # fmt: skip
    return 0


def _run(args: argparse.Namespace) -> int:
    from scheduler.experiment.grid import run_experiment
    from scheduler.experiment.spec import ExperimentError

    spec = _load(args.file)
    if args.workers is not None and args.workers < 1:
        raise CommandError(f"--workers {args.workers}: must be at least 1")
    if args.workers is not None and args.cluster is not None:
        raise CommandError("--workers sizes the local cluster: not with --cluster")
    outside = sorted(set(args.only_seeds or []) - set(spec.seeds))
    if outside:
        raise CommandError(f"--only-seeds {outside[0]}: the experiment's seeds are "
                           f"{', '.join(map(str, spec.seeds))}")  # fmt: skip
    out = args.out or Path("runs") / spec.name
    try:
        code = run_experiment(
            spec, out, address=args.cluster, workers=args.workers, only_seeds=args.only_seeds,
            progress_s=args.progress_s, stream=sys.stdout,
        )  # fmt: skip
    except ExperimentError as err:
        raise CommandError(str(err)) from None
    except OSError as err:  # e.g. no Dask scheduler at --cluster
        raise CommandError(f"dask: {err}") from None
    if code != 130:  # the tables; the figures are `experiment table`'s
        _write_table(out, docs=None, readme=None, figures=False, command=_command(args))
    return code


def _command(args: argparse.Namespace) -> str:
    parts = [str(args.file)]
    if args.out is not None:
        parts += ["--out", str(args.out)]
    if args.only_seeds:
        parts += ["--only-seeds", *map(str, args.only_seeds)]
    return shlex.join(parts)


def _table(args: argparse.Namespace) -> int:
    if args.readme is not None and args.docs is None:
        raise CommandError("--readme copies the headline of the record --docs writes: give both")
    _write_table(args.folder, docs=args.docs, readme=args.readme,
                 figures=not args.no_figures, command=f"FILE --out {args.folder}")  # fmt: skip
    return 0


def _write_table(
    folder: Path, *, docs: Path | None, readme: Path | None, figures: bool, command: str
) -> None:
    from scheduler.experiment.grid import commit_of_code
    from scheduler.experiment.results import (
        load_results,
        paper_table,
        record_name,
        results_record,
        update_readme_headline,
        write_figures,
        write_tidy,
    )
    from scheduler.experiment.spec import ExperimentError

    try:
        results = load_results(folder)
    except ExperimentError as err:
        raise CommandError(str(err)) from None
    written = write_tidy(results)
    table = paper_table(results)
    (folder / "table.md").write_text(table, encoding="utf-8")
    record = results_record(results, commit_now=commit_of_code(), command=command)
    targets = [folder / record_name(results)]
    if docs is not None:
        docs.mkdir(parents=True, exist_ok=True)
        targets.append(docs / record_name(results))
    for target in targets:
        target.write_text(record, encoding="utf-8")
    if figures and results.cells:
        written += [p for p in write_figures(results) if p.parent == folder]
    if readme is not None:
        try:
            update_readme_headline(readme, targets[-1])
        except ExperimentError as err:
            raise CommandError(str(err)) from None
    print(table, end="")
    for path in [*written, folder / "table.md", *targets]:
        print(f"wrote {path}")
