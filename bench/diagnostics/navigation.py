"""Does the learned repertoire navigate, and does RTE adapt it to a damaged leg?

Runs ``rfqd-rt navigate``'s trials (the default maze, ``--trials`` each, default 5) for:

- the RF-QD run's archive, intact robot, learning on;
- the archive of a random-controller run of as many real evaluations (``rfqd-rt run
  --variant random-recovery --evaluations N``: random controllers, walked back by the
  archive's, so that it lasts as long as RF-QD; plain ``random`` leaves the zone within
  about 10 executions), whole: what chance finds with the same robot time;
- the RF-QD archive with leg ``--damage`` (default 1) damaged as ``--damage-kind`` says
  (``limp``, the default: without force; ``locked``: held at its stand angles), RTE on, then
  off;

and prints one row per case: success rate, median actions, median simulated time (over
all trials, failures at their last action), collisions per trial.

    python -m bench.diagnostics.navigation --rfqd runs/<rfqd run> --random runs/<random run>
        [--trials 5] [--damage 1] [--damage-kind limp] [--mazes FILE ...]

With ``--weights 0 1 [--sizes 50 100]`` it instead walks the RF-QD archive (and subsets of
it) at each ``navigation.uncertainty_weight``: does weighing the GP's uncertainty make a
larger repertoire take no more actions?
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from replay.checkpoint import read_checkpoint
from replay.run_directory import RunDirectory
from rfqd_rt.maze import load_maze
from scheduler.navigation.trials import DAMAGE_KINDS, TrialResult, load_repertoire, navigate

# Two runs are "of as many evaluations" within this share (a run ends between executions).
EVALUATIONS_TOLERANCE = 0.05


def run_evaluations(path: Path) -> int:
    """Real evaluations of the run at ``path``, from its last checkpoint."""
    directory = RunDirectory.existing(path)
    config = directory.recorded_config()
    return read_checkpoint(directory.checkpoint_path, config).algorithm.evaluations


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
        "--random",
        type=Path,
        help="a random-recovery run of as many evaluations (its row skipped if not given)",
    )
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--damage", type=int, default=1, help="0: no damaged-leg rows")
    parser.add_argument("--damage-kind", default="limp", choices=DAMAGE_KINDS)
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
        evaluations = run_evaluations(args.rfqd)
        cases.append((f"RF-QD archive ({size} controllers, {evaluations} evaluations)",
                      args.rfqd, None, None, None, []))  # fmt: skip
        if args.random is not None:
            random_evaluations = run_evaluations(args.random)
            if abs(random_evaluations - evaluations) > EVALUATIONS_TOLERANCE * evaluations:
                sys.exit(f"--random: {random_evaluations} evaluations, RF-QD's run "
                         f"{evaluations}: they must match within 5 % (rfqd-rt run --variant "
                         f"random-recovery --evaluations {evaluations})")  # fmt: skip
            random_size = len(load_repertoire(args.random)[0])
            cases.append((f"random controllers ({random_size} controllers, "
                          f"{random_evaluations} evaluations)", args.random, None, None, None,
                          []))  # fmt: skip
        if args.damage:
            for learning, text in ((True, "on"), (False, "off")):
                cases.append((f"RF-QD, leg {args.damage} {args.damage_kind}, RTE {text}", args.rfqd,
                              args.damage, learning, None, []))  # fmt: skip
    for maze_path in args.mazes:
        maze = load_maze(maze_path)
        rows = []
        for name, run, damage, learning, controllers, extra in cases:
            print(f"== {maze.name}: {name}", flush=True)
            results, _ = navigate(
                run, maze, trials=args.trials, damage_leg=damage, learning=learning,
                damage_kind=args.damage_kind, overrides=[*fast, *extra], controllers=controllers,
                out=sys.stdout,
            )  # fmt: skip
            rows.append(row(name, results))
        print(f"\n{args.trials} trials each, maze {maze.name}")
        print("| repertoire | success | median actions | median time | collisions / trial |")
        print("|---|---|---|---|---|")
        for line in rows:
            print(line, flush=True)


if __name__ == "__main__":
    main()
