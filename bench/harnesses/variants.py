"""The paper's variants on the simulated robot, side by side, paired by seed.

Runs each of ``--variants`` (default the paper's four: ``rfqd``, ``no-da``, ``no-recovery``,
``map-elites``; also ``random`` and ``random-recovery``, chance's baseline) for ``--seeds``
seeds from ``--first-seed``, each until ``--evaluations`` real evaluations or until the robot
leaves the recovery zone (which ends the variants without recovery), at full speed, on
``--schedule`` (sequential by default; both are reproducible: the learner's compute is
charged on the simulated clock). Each run is ``rfqd-rt run`` as a user starts it, in its own
process with its own bus port, recorded in ``--out`` (default a temporary folder), two at a
time by default; the tables are read off each run's ``metrics.csv``.

Prints one row per run (with why it stopped) and four tables:

1. medians over seeds: real evaluations done, the evaluation at which the robot left the
   recovery zone ("-" if it never did), archive size, coverage, max fitness, QD score and QD
   score per evaluation;
2. the QD score after k real evaluations (``--at``; median over the runs that got that far):
   the paper's comparison of sample efficiency. k counts evaluations, not executions: a
   preempted execution is not one;
3. paired by seed, ``rfqd``'s QD score at k over each other variant's: the median ratio, its
   range and in how many seeds rfqd's is higher (the issue's "beats X's from k = 50");
4. paired by seed, each variant's QD score at the evaluation where that seed's MAP-Elites
   run ended (the fair "per real evaluation" comparison: same seed, same count).

    python -m bench.harnesses.variants --evaluations 200 [--seeds 3] [--first-seed 0]
        [--variants ...] [--schedule sequential|concurrent] [--at 10 20 50 100 200]
        [--workers 2] [--set SECTION.KEY=VALUE] [--out DIR]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from bench.common import ROOT
from replay.run_directory import read_metrics

# The CLI's last line: "stopped after N evaluations[ (+M preempted)]: REASON (...)".
_STOPPED = re.compile(r"^stopped after \d+ evaluations(?: \(\+\d+ preempted\))?: (.*) \(")
ZONE_EXIT = "left the recovery zone"

PAPER_VARIANTS = ("rfqd", "no-da", "no-recovery", "map-elites")
ALL_VARIANTS = (*PAPER_VARIANTS, "random", "random-recovery")
CHECKPOINTS = (10, 20, 50, 100, 200)

# (real evaluations so far, QD score) after each execution of a run, in order.
History = list[tuple[int, float]]


def qd_at(history: History, k: int) -> float | None:
    """The QD score once ``k`` real evaluations were done (None: the run did fewer).

    Args:
        history: (evaluations so far, QD score) after each execution, in order; a preempted
            execution repeats the count before it.
        k: real evaluations, >= 1.
    """
    # The k-th evaluation's row: a preempted execution after it leaves the archive as it was.
    return next((qd_score for evaluations, qd_score in history if evaluations >= k), None)


def paired_ratios(mine: dict[int, History], theirs: dict[int, History], k: int) -> list[float]:
    """``mine``'s QD score at ``k`` over ``theirs``', for each seed where both got that far
    and theirs is positive (seeds in ascending order)."""
    ratios = []
    for seed in sorted(set(mine) & set(theirs)):
        a, b = qd_at(mine[seed], k), qd_at(theirs[seed], k)
        if a is not None and b is not None and b > 0:
            ratios.append(a / b)
    return ratios


class RunFailedError(Exception):
    """A run's process failed (its message names the run and its last line)."""


def read_history(metrics_csv: Path) -> tuple[History, list[dict[str, str]]]:
    """A run's ``metrics.csv``: its (evaluations, QD score) history and its rows."""
    rows = read_metrics(metrics_csv)
    return [(int(r["evaluations"]), float(r["qd_score"])) for r in rows], rows


def run_one(
    variant: str, seed: int, evaluations: int, schedule: str, overrides: tuple[str, ...],
    run_dir: Path,
) -> dict:  # fmt: skip
    """One run as a user starts it (``rfqd-rt run``, its own process, recorded and
    checkpointed in ``run_dir``: a checkpoint's snapshot of the learner costs simulated
    time too, so a run without one would not be the user's), read off its ``metrics.csv``."""
    argv = [sys.executable, "-m", "scheduler.cli", "run", "--variant", variant,
            "--schedule", schedule, "--seed", str(seed), "--evaluations", str(evaluations),
            "--speed", "max", "--run-dir", str(run_dir),
            # Each run its own free port: two workers never clash, nor with a daemon.
            "--set", 'bus.listen=["tcp/127.0.0.1:0"]',
            *(f for kv in overrides for f in ("--set", kv))]  # fmt: skip
    wall = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=False)
    lines = done.stdout.splitlines()
    stopped = next((m for m in map(_STOPPED.match, reversed(lines)) if m), None)
    if done.returncode != 0 or stopped is None:
        tail = (done.stderr.strip() or done.stdout.strip()).splitlines()
        raise RunFailedError(f"{variant} seed {seed}: exit {done.returncode}: "
                           f"{tail[-1] if tail else 'no output'}")  # fmt: skip
    history, rows = read_history(run_dir / "metrics.csv")
    last = rows[-1] if rows else {}
    done_evaluations = history[-1][0] if history else 0
    completed = [r for r in rows if r["outcome"] == "completed"]
    return {
        "variant": variant,
        "seed": seed,
        "evaluations": done_evaluations,
        "left_at": done_evaluations if stopped.group(1) == ZONE_EXIT else None,
        "size": int(last.get("archive_size", 0)),
        "coverage": float(last.get("coverage", 0.0)),
        "max_fitness": float(last.get("max_fitness", "nan")),
        "qd_score": float(last.get("qd_score", 0.0)),
        "qd_per_eval": float(last.get("qd_score", 0.0)) / max(1, done_evaluations),
        "recoveries": sum(r["mode"] == "recover" for r in completed),
        "stop": stopped.group(1),
        "qd_history": history,
        "wall_s": time.perf_counter() - wall,
    }


def _median(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def _histories(rows: list[dict], variant: str) -> dict[int, History]:
    return {r["seed"]: r["qd_history"] for r in rows if r["variant"] == variant}


def print_tables(
    rows: list[dict], variants: Sequence[str], evaluations: int, at: Sequence[int]
) -> None:
    """The four tables of the module docstring, of ``rows`` (:func:`run_one` results)."""
    seeds = sorted({r["seed"] for r in rows})
    print()
    print(f"medians over {len(seeds)} seeds, budget {evaluations} real evaluations:")
    print(
        "| variant | real evaluations | left the recovery zone at | archive size | coverage "
        "| max fitness | QD score | QD score / evaluation |"
    )
    print("|" + "---|" * 8)
    for variant in variants:
        mine = [r for r in rows if r["variant"] == variant]
        if not mine:  # every run of it failed (named under the tables)
            print(f"| {variant} |" + " - |" * 7)
            continue
        left = [r["left_at"] for r in mine if r["left_at"] is not None]
        left_text = (
            f"{statistics.median(left):.0f} ({len(left)}/{len(mine)} runs)" if left else "never"
        )
        print(
            f"| {variant} | {_median(mine, 'evaluations'):.0f} | {left_text} "
            f"| {_median(mine, 'size'):.0f} "
            f"| {100 * _median(mine, 'coverage'):.1f}% | {_median(mine, 'max_fitness'):+.3f} "
            f"| {_median(mine, 'qd_score'):.1f} | {_median(mine, 'qd_per_eval'):.3f} |"
        )
    marks = [k for k in at if k <= evaluations]
    print()
    print("QD score after k real evaluations (median over the runs that got that far):")
    print("| variant | " + " | ".join(f"k = {k}" for k in marks) + " |")
    print("|" + "---|" * (len(marks) + 1))
    for variant in variants:
        histories = _histories(rows, variant)
        cells = []
        for k in marks:
            reached = [s for s in (qd_at(h, k) for h in histories.values()) if s is not None]
            cells.append(f"{statistics.median(reached):.1f} ({len(reached)})" if reached else "-")
        print(f"| {variant} | " + " | ".join(cells) + " |")
    if "rfqd" in variants and len(variants) > 1:
        print()
        print(
            "rfqd's QD score at k over each variant's, paired by seed: median ratio (range), "
            "seeds where rfqd's is higher:"
        )
        print("| against | " + " | ".join(f"k = {k}" for k in marks) + " |")
        print("|" + "---|" * (len(marks) + 1))
        rfqd = _histories(rows, "rfqd")
        for variant in variants:
            if variant == "rfqd":
                continue
            cells = []
            for k in marks:
                r = paired_ratios(rfqd, _histories(rows, variant), k)
                cells.append(
                    f"{statistics.median(r):.2f}x ({min(r):.2f}-{max(r):.2f}), "
                    f"{sum(x > 1 for x in r)}/{len(r)}"
                    if r
                    else "-"
                )
            print(f"| {variant} | " + " | ".join(cells) + " |")
    baseline = {r["seed"]: r for r in rows if r["variant"] == "map-elites"}
    if baseline:
        print()
        print("QD score at the evaluation where the same seed's map-elites run ended:")
        ended = sorted(baseline)
        print("| variant | " + " | ".join(
            f"seed {s} (n = {baseline[s]['evaluations']})" for s in ended) + " |")  # fmt: skip
        print("|" + "---|" * (len(ended) + 1))
        for variant in variants:
            histories = _histories(rows, variant)
            cells = []
            for seed in ended:
                n = baseline[seed]["evaluations"]
                score = qd_at(histories[seed], n) if seed in histories and n > 0 else None
                cells.append("-" if score is None else f"{score:.1f}")
            print(f"| {variant} | " + " | ".join(cells) + " |")


def _results(runs: list[tuple], workers: int) -> Iterator[dict | str]:
    """Each run's :func:`run_one` result as it finishes, ``workers`` at a time (a failed
    run's line instead of its result)."""
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        for future in concurrent.futures.as_completed([pool.submit(run_one, *r) for r in runs]):
            try:
                yield future.result()
            except RunFailedError as failure:
                yield str(failure)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=200)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=list(PAPER_VARIANTS), choices=ALL_VARIANTS)
    parser.add_argument("--schedule", choices=("sequential", "concurrent"), default="sequential")
    parser.add_argument("--at", type=int, nargs="+", default=list(CHECKPOINTS))
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument(
        "--out", type=Path, help="keep each run's folder here (default: a temporary one)"
    )
    args = parser.parse_args(argv)
    for name, value in (("--evaluations", args.evaluations), ("--seeds", args.seeds),
                        ("--workers", args.workers), *(("--at", k) for k in args.at)):  # fmt: skip
        if value < 1:
            parser.error(f"{name} {value}: must be >= 1")
    if args.first_seed < 0:
        parser.error(f"--first-seed {args.first_seed}: must be >= 0")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(v, s) for v in args.variants for s in seeds]
    with tempfile.TemporaryDirectory(prefix="variants-") as scratch:
        out = args.out or Path(scratch)
        runs = [(v, s, args.evaluations, args.schedule, tuple(args.overrides),
                 out / f"{v}-s{s}") for v, s in jobs]  # fmt: skip
        taken = [r[-1].name for r in runs if r[-1].exists()]
        if taken:
            parser.error(f"--out {out}: {taken[0]} exists already (give a new folder)")
        rows, failures = _run_all(runs, args.workers, len(jobs))
    if rows:
        print_tables(rows, args.variants, args.evaluations, sorted(set(args.at)))
    for failure in failures:
        print(f"variants.py: error: {failure}", file=sys.stderr)
    return 1 if failures else 0


def _run_all(runs: list[tuple], workers: int, total: int) -> tuple[list[dict], list[str]]:
    """Every run, a line each as it finishes; the results, and a line per failed run."""
    rows: list[dict] = []
    failures: list[str] = []
    for r in _results(runs, workers):
        if isinstance(r, str):
            failures.append(r)
            print(f"  FAILED {r}; {len(rows) + len(failures)}/{total} runs done", flush=True)
            continue
        rows.append(r)
        left = "-" if r["left_at"] is None else r["left_at"]
        print(
            f"  {r['variant']:15s} seed {r['seed']}: {r['evaluations']:4d} evaluations "
            f"(left at {left}), archive {r['size']:3d}, coverage {100 * r['coverage']:4.1f}%, "
            f"max fitness {r['max_fitness']:+.3f}, QD score {r['qd_score']:6.1f}, "
            f"recoveries {r['recoveries']}, {r['wall_s']:.0f} s ({r['stop']}); "
            f"{len(rows) + len(failures)}/{total} runs done",
            flush=True,
        )
    return rows, failures


if __name__ == "__main__":
    raise SystemExit(main())
