"""Does the learned repertoire navigate, and does RTE adapt it to a damaged leg?

Runs ``rfqd-rt navigate``'s trials (the default maze, ``--trials`` each, default 5) for:

- the RF-QD run's archive, intact robot, learning on;
- the random-controller run's archive, drawn down to the same number of controllers;
- the RF-QD archive with leg ``--damage`` (default 1) without force, RTE on, then off;

and prints one row per case: success rate, median actions, median simulated time (over
all trials, failures at their last action), collisions per trial.

    .venv/bin/python bench/navigation.py --rfqd runs/<rfqd run> --random runs/<random run>
        [--trials 5] [--damage 1]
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
    parser.add_argument("--random", type=Path, required=True)
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--damage", type=int, default=1)
    args = parser.parse_args()
    maze = load_maze()
    size = len(load_repertoire(args.rfqd)[0])
    random_size = len(load_repertoire(args.random)[0])
    if random_size < size:
        sys.exit(f"the random archive has {random_size} controllers, fewer than RF-QD's {size}: "
                 "run the random variant longer")  # fmt: skip
    fast = [("run.speed", float("inf"))]
    cases = [
        (f"RF-QD archive ({size})", args.rfqd, None, None, None),
        (f"random archive ({size} of {random_size})", args.random, None, None, size),
        (f"RF-QD, leg {args.damage} damaged, RTE on", args.rfqd, args.damage, True, None),
        (f"RF-QD, leg {args.damage} damaged, RTE off", args.rfqd, args.damage, False, None),
    ]
    rows = []
    for name, run, damage, learning, controllers in cases:
        print(f"== {name}", flush=True)
        results, _ = navigate(run, maze, trials=args.trials, damage_leg=damage, learning=learning,
                              overrides=fast, controllers=controllers, out=sys.stdout)  # fmt: skip
        rows.append(row(name, results))
    print(f"\n{args.trials} trials each, maze {maze.name}")
    print("| repertoire | success | median actions | median time | collisions / trial |")
    print("|---|---|---|---|---|")
    for line in rows:
        print(line)


if __name__ == "__main__":
    main()
