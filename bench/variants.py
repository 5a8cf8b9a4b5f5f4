"""The paper's variants on the simulated robot, side by side, paired by seed.

Runs each of ``--variants`` (default the paper's four: ``rfqd``, ``no-da``, ``no-recovery``,
``map-elites``; also ``random`` and ``random-recovery``, chance's baseline) for ``--seeds``
seeds from ``--first-seed``, each until ``--evaluations`` real evaluations or until the robot
leaves the recovery zone (which ends the variants without recovery), at full speed, on
``--schedule`` (sequential by default; both are reproducible: the learner's compute is
charged on the simulated clock). Runs go to worker processes (spawned, one torch thread
each; in this process with ``--workers 1``), two at a time by default, each with its own
bus port.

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

    .venv/bin/python bench/variants.py --evaluations 200 [--seeds 3] [--first-seed 0]
        [--variants ...] [--schedule sequential|concurrent] [--at 10 20 50 100 200]
        [--workers 2] [--set SECTION.KEY=VALUE]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import statistics
import time
from collections.abc import Iterator, Sequence

PAPER_VARIANTS = ("rfqd", "no-da", "no-recovery", "map-elites")
ALL_VARIANTS = (*PAPER_VARIANTS, "random", "random-recovery")
MODEL_VARIANTS = ("rfqd", "no-recovery")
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
    score = None
    for evaluations, qd_score in history:
        if evaluations > k:
            break
        score = qd_score
    reached = any(evaluations >= k for evaluations, _ in history)
    return score if reached else None


def paired_ratios(mine: dict[int, History], theirs: dict[int, History], k: int) -> list[float]:
    """``mine``'s QD score at ``k`` over ``theirs``', for each seed where both got that far
    and theirs is positive (seeds in ascending order)."""
    ratios = []
    for seed in sorted(set(mine) & set(theirs)):
        a, b = qd_at(mine[seed], k), qd_at(theirs[seed], k)
        if a is not None and b is not None and b > 0:
            ratios.append(a / b)
    return ratios


def run_one(
    variant: str, seed: int, evaluations: int, schedule: str, overrides: tuple[str, ...]
) -> dict:
    if variant in MODEL_VARIANTS:
        import torch

        torch.set_num_threads(1)
    from rfqd_rt.config import parse_config
    from scheduler.episode import StopReason
    from scheduler.simulated_run import run_simulated_session

    config = parse_config(
        "", [f"run.variant={variant}", f"run.seed={seed}", f"run.evaluations={evaluations}",
             "run.speed=inf", f"run.schedule={schedule}",
             # Each run its own free port: two workers never clash, nor with a daemon.
             'bus.listen=["tcp/127.0.0.1:0"]', *overrides],
    )  # fmt: skip
    wall = time.perf_counter()
    history: History = []

    def record(report) -> None:
        done = report.evaluations if report.evaluations is not None else len(history) + 1
        history.append((done, report.metrics.qd_score))

    summary = run_simulated_session(config, on_episode=record)
    m = summary.metrics
    return {
        "variant": variant,
        "seed": seed,
        "evaluations": summary.evaluations,
        "left_at": summary.evaluations
        if summary.stop_reason == StopReason.LEFT_RECOVERY_ZONE
        else None,
        "size": m.size,
        "coverage": m.coverage,
        "max_fitness": m.max_fitness,
        "qd_score": m.qd_score,
        "qd_per_eval": m.qd_score / max(1, summary.evaluations),
        "recoveries": sum(v for k, v in summary.mode_counts.items() if k.value == "recover"),
        "stop": summary.stop_reason,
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


def _results(runs: list[tuple], workers: int) -> Iterator[dict]:
    """Each run's :func:`run_one` result as it finishes: in this process with one worker
    (no torch thread setting for the runs without a model), else in spawned workers."""
    if workers == 1:
        for run in runs:
            yield run_one(*run)
        return
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        for future in concurrent.futures.as_completed([pool.submit(run_one, *r) for r in runs]):
            yield future.result()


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
    args = parser.parse_args(argv)
    for name, value in (("--evaluations", args.evaluations), ("--seeds", args.seeds),
                        ("--workers", args.workers), *(("--at", k) for k in args.at)):  # fmt: skip
        if value < 1:
            parser.error(f"{name} {value}: must be >= 1")
    if args.first_seed < 0:
        parser.error(f"--first-seed {args.first_seed}: must be >= 0")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(v, s) for v in args.variants for s in seeds]
    rows: list[dict] = []
    runs = [(v, s, args.evaluations, args.schedule, tuple(args.overrides)) for v, s in jobs]
    for r in _results(runs, args.workers):
        rows.append(r)
        left = "-" if r["left_at"] is None else r["left_at"]
        print(
            f"  {r['variant']:15s} seed {r['seed']}: {r['evaluations']:4d} evaluations "
            f"(left at {left}), archive {r['size']:3d}, coverage {100 * r['coverage']:4.1f}%, "
            f"max fitness {r['max_fitness']:+.3f}, QD score {r['qd_score']:6.1f}, "
            f"recoveries {r['recoveries']}, {r['wall_s']:.0f} s ({r['stop']}); "
            f"{len(rows)}/{len(jobs)} runs done",
            flush=True,
        )
    print_tables(rows, args.variants, args.evaluations, sorted(set(args.at)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
