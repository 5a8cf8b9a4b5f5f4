"""The paper's four variants on the simulated robot, side by side.

Runs ``rfqd``, ``no-da``, ``no-recovery`` and ``map-elites`` for ``--seeds`` seeds, each until
``--evaluations`` real evaluations or until the robot leaves the recovery zone (which ends
the variants without recovery), at full speed, on the sequential schedule. Runs go to
worker processes (spawned, one torch thread each), two at a time by default.

Prints one row per run (with why it stopped) and two tables of medians over seeds:

1. real evaluations done, the evaluation at which the robot left the recovery zone ("-" if
   it never did), archive size, coverage, max fitness, QD score and QD score per evaluation;
2. QD score after 10, 20, 50, 100 and 200 real evaluations, over the runs that got that
   far: the paper's comparison of sample efficiency (same number of real evaluations);
3. paired by seed, each variant's QD score at the evaluation where that seed's MAP-Elites
   run ended (the fair "per real evaluation" comparison: same seed, same count).

    .venv/bin/python bench/variants.py --evaluations 200 [--seeds 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import statistics
import time

VARIANTS = ("rfqd", "no-da", "no-recovery", "map-elites")
CHECKPOINTS = (10, 20, 50, 100, 200)


def run_one(variant: str, seed: int, evaluations: int, overrides: tuple[str, ...]) -> dict:
    import torch

    torch.set_num_threads(1)
    from rfqd_rt.config import parse_config
    from scheduler.episode import StopReason
    from scheduler.simulated_run import run_simulated_session

    config = parse_config(
        "", [f"run.variant={variant}", f"run.seed={seed}", f"run.evaluations={evaluations}",
             "run.speed=inf", "run.schedule=sequential", *overrides],
    )  # fmt: skip
    wall = time.perf_counter()
    history: list[float] = []
    summary = run_simulated_session(config, on_episode=lambda r: history.append(r.metrics.qd_score))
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=200)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    jobs = [(v, s) for v in args.variants for s in range(args.seeds)]
    rows: list[dict] = []
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=context) as pool:
        futures = {
            pool.submit(run_one, v, s, args.evaluations, tuple(args.overrides)): (v, s)
            for v, s in jobs
        }
        for future in concurrent.futures.as_completed(futures):
            r = future.result()
            rows.append(r)
            left = "-" if r["left_at"] is None else r["left_at"]
            print(
                f"  {r['variant']:12s} seed {r['seed']}: {r['evaluations']:4d} evaluations "
                f"(left at {left}), archive {r['size']:3d}, coverage {100 * r['coverage']:4.1f}%, "
                f"max fitness {r['max_fitness']:+.3f}, QD score {r['qd_score']:6.1f}, "
                f"recoveries {r['recoveries']}, {r['wall_s']:.0f} s ({r['stop']})",
                flush=True,
            )
    print()
    print(f"medians over {args.seeds} seeds, budget {args.evaluations} real evaluations:")
    header = (
        "| variant | real evaluations | left the recovery zone at | archive size | coverage "
        "| max fitness | QD score | QD score / evaluation |"
    )
    print(header)
    print("|" + "---|" * 8)
    for variant in args.variants:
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
    marks = [k for k in CHECKPOINTS if k <= args.evaluations]
    print()
    print("QD score after k real evaluations (median over the runs that got that far):")
    print("| variant | " + " | ".join(f"k = {k}" for k in marks) + " |")
    print("|" + "---|" * (len(marks) + 1))
    for variant in args.variants:
        mine = [r for r in rows if r["variant"] == variant]
        cells = []
        for k in marks:
            reached = [r["qd_history"][k - 1] for r in mine if len(r["qd_history"]) >= k]
            cells.append(f"{statistics.median(reached):.1f} ({len(reached)})" if reached else "-")
        print(f"| {variant} | " + " | ".join(cells) + " |")
    baseline = {r["seed"]: r for r in rows if r["variant"] == "map-elites"}
    if baseline:
        print()
        print("QD score at the evaluation where the same seed's map-elites run ended:")
        seeds = sorted(baseline)
        print("| variant | " + " | ".join(
            f"seed {s} (n = {baseline[s]['evaluations']})" for s in seeds) + " |")  # fmt: skip
        print("|" + "---|" * (len(seeds) + 1))
        for variant in args.variants:
            cells = []
            for seed in seeds:
                run = next((r for r in rows if r["variant"] == variant and r["seed"] == seed), None)
                n = baseline[seed]["evaluations"]
                ok = run is not None and len(run["qd_history"]) >= n > 0
                cells.append(f"{run['qd_history'][n - 1]:.1f}" if ok else "-")
            print(f"| {variant} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
