"""Does the learned repertoire navigate, and does RTE adapt it to a damaged leg?

Runs ``rfqd-rt navigate``'s trials (the default maze, ``--trials`` each, default 5) for:

- the RF-QD run's archive, intact robot, learning on;
- the random-controller run's archive, drawn down to the same number of controllers;
- the RF-QD archive with leg ``--damage`` (default 1) without force, RTE on, then off;

and prints one row per case: success rate, median actions, median simulated time (over
all trials, failures at their last action), collisions per trial.

    .venv/bin/python bench/navigation.py --rfqd runs/<rfqd run> --random runs/<random run>
        [--trials 5] [--damage 1] [--mazes FILE ...]

With ``--weights 0 1 [--sizes 50 100]`` it instead walks the RF-QD archive (and subsets of
it) at each ``navigation.uncertainty_weight``: does weighing the GP's uncertainty make a
larger repertoire take no more actions?
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from rfqd_rt.maze import load_maze
from scheduler.navigation import TrialResult, load_repertoire, navigate


def row(name: str, results: list[TrialResult]) -> str:
    success = sum(r.success for r in results) / len(results)
    actions = statistics.median(r.actions for r in results)
    time_s = statistics.median(r.time_s for r in results)
    collisions = statistics.mean(r.collisions for r in results)
    return (f"| {name} | {success:.0%} ({sum(r.success for r in results)}/{len(results)}) | "
            f"{actions:g} | {time_s:.0f} s | {collisions:.1f} |")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rfqd", type=Path, required=True)
    parser.add_argument(
        "--random", type=Path, help="a random-controller run (its row skipped if not given)"
    )
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--damage", type=int, default=1, help="0: no damaged-leg rows")
    parser.add_argument(
        "--mazes", type=Path, nargs="+", default=[None],
        help="maze files (default: the shipped default maze)",
    )  # fmt: skip
    parser.add_argument(
        "--weights", type=float, nargs="+", default=None,
        help="instead: the RF-QD archive at each navigation.uncertainty_weight (and each of "
        "--sizes), to see whether weighing the GP's uncertainty helps",
    )  # fmt: skip
    parser.add_argument("--sizes", type=int, nargs="+", default=[], help="with --weights")
    args = parser.parse_args()
    size = len(load_repertoire(args.rfqd)[0])
    fast = [("run.speed", float("inf"))]
    Case = tuple[str, Path, int | None, bool | None, int | None, list]
    cases: list[Case] = []
    if args.weights is not None:
        for n in [*args.sizes, None]:
            for w in args.weights:
                label = f"RF-QD, {n or size} controllers, uncertainty weight {w:g}"
                weight = [("navigation.uncertainty_weight", w)]
                cases.append((label, args.rfqd, None, None, n, weight))
    else:
        cases.append((f"RF-QD archive ({size})", args.rfqd, None, None, None, []))
        if args.random is not None:
            random_size = len(load_repertoire(args.random)[0])
            if random_size < size:
                sys.exit(f"the random archive has {random_size} controllers, fewer than "
                         f"RF-QD's {size}: run the random variant longer")  # fmt: skip
            cases.append((f"random archive ({size} of {random_size})", args.random, None,
                          None, size, []))  # fmt: skip
        if args.damage:
            for learning, text in ((True, "on"), (False, "off")):
                cases.append((f"RF-QD, leg {args.damage} damaged, RTE {text}", args.rfqd,
                              args.damage, learning, None, []))  # fmt: skip
    for maze_path in args.mazes:
        maze = load_maze(maze_path)
        rows = []
        for name, run, damage, learning, controllers, extra in cases:
            print(f"== {maze.name}: {name}", flush=True)
            results, _ = navigate(
                run, maze, trials=args.trials, damage_leg=damage, learning=learning,
                overrides=[*fast, *extra], controllers=controllers, out=sys.stdout,
            )  # fmt: skip
            rows.append(row(name, results))
        print(f"\n{args.trials} trials each, maze {maze.name}")
        print("| repertoire | success | median actions | median time | collisions / trial |")
        print("|---|---|---|---|---|")
        for line in rows:
            print(line, flush=True)


if __name__ == "__main__":
    main()
