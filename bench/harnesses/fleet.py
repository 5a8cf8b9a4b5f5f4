"""A fleet of 1, 2 and 4 simulated robots learning one repertoire: does sharing pay?

Each cell is one fleet as a user starts it::

    rfqd-rt fleet --robots N --duration D --speed X --seed K --listen tcp/127.0.0.1:<free>

(router, one fleet learner, N daemons; each robot the same simulated time budget D), and
is measured from its ``fleet.csv``: the shared archive after every judged execution, with
the judging robot's clock. For every seed the 1-robot fleet is the baseline, run in the
same call:

- **time to the baseline's final QD score**: the first robot time at which the shared
  archive's QD score reaches the 1-robot fleet's final one, as a fraction of D (target for
  4 robots: <= 1/3);
- **QD score at equal total evaluations**: the shared archive's QD score when the fleet had
  judged as many executions as the 1-robot fleet did in all of D, as a ratio of the
  baseline's final one (target: >= 0.9, sharing costs no sample efficiency).

Medians over ``--seeds`` (min-max beside them), in ``OUT/fleet.md``; ``OUT/fleet.png``
plots the shared archive's QD score and coverage against total real evaluations and
against robot time, every cell overlaid. Finished cells are kept: run it again with the
same ``--out`` and only what is missing runs. The learner's compute is charged on each
robot's simulated clock (as for one robot); the fleet's learner serves every robot, so all
N robots share its compute, as they would share one learner on the lab's machine. Fleet
runs are not reproducible byte for byte: which robot's job the shared learner runs first
depends on timing (a single robot's run still is).

    python -m bench.harnesses.fleet [--robots 1 2 4] [--duration 6m] [--speed 2] [--seeds 3]
        [--out runs/bench-fleet] [--set KEY=VALUE ...]

``--set`` goes to every daemon (default: a lighter network, ``model.hidden_units=100`` and
``imagination.batch_size=128``, so that four robots and their learner hold ``--speed 2`` on
two cores; the modelled compute cost does not depend on the network's width).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench.common import CLI, ROOT

LIGHT = ["model.hidden_units=100", "imagination.batch_size=128"]


def _free_endpoint() -> str:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


def run_cell(robots: int, seed: int, args: argparse.Namespace) -> dict[str, object]:
    """One fleet, start to end, and what its ``fleet.csv`` says."""
    folder = args.out / f"robots{robots}-s{seed}"
    if not (folder / "fleet.csv").exists() or not _finished(folder, robots):
        sets = [a for s in (args.set or LIGHT) for a in ("--set", s)]
        argv = [*CLI, "fleet", "--robots", str(robots), "--duration", args.duration,
                "--speed", args.speed, "--seed", str(seed), "--listen", _free_endpoint(),
                "--every", "60", "--run-dir", str(folder), *sets]  # fmt: skip
        if (folder / "fleet.json").exists():  # cut short before: start it afresh
            import shutil

            shutil.rmtree(folder)
        started = time.monotonic()
        result = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
        wall = time.monotonic() - started
        if result.returncode != 0:
            print(result.stdout[-2000:], result.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"fleet of {robots}, seed {seed}: exit {result.returncode}")
        (folder / "wall_s.txt").write_text(f"{wall:.1f}\n")
    rows = list(csv.DictReader((folder / "fleet.csv").open()))
    wall = float((folder / "wall_s.txt").read_text())
    return {"robots": robots, "seed": seed, "rows": rows, "wall_s": wall}


def _finished(folder: Path, robots: int) -> bool:
    return (folder / "wall_s.txt").exists() and len(list(folder.glob("*/metrics.csv"))) == robots


def _measure(cell: dict, baseline: dict, duration_s: float) -> dict[str, float]:
    rows, base = cell["rows"], baseline["rows"]
    final_qd = float(rows[-1]["qd_score"])
    base_qd, base_evals = float(base[-1]["qd_score"]), int(base[-1]["evaluations"])
    reached = [float(r["robot_time_s"]) for r in rows if float(r["qd_score"]) >= base_qd]
    at_equal = [float(r["qd_score"]) for r in rows if int(r["evaluations"]) <= base_evals]
    sim_s = max(float(r["robot_time_s"]) for r in rows)
    return {
        "evaluations": int(rows[-1]["evaluations"]),
        "qd": final_qd,
        "coverage": 100 * float(rows[-1]["coverage"]),
        "time_fraction": (min(reached) / duration_s) if reached else float("nan"),
        "equal_evals_ratio": (at_equal[-1] / base_qd) if at_equal and base_qd else float("nan"),
        "speed": sim_s / cell["wall_s"],
    }


def _summary(values: list[float], digits: int = 2) -> str:
    finite = [v for v in values if v == v]
    if not finite:
        return "not reached"
    text = f"{statistics.median(finite):.{digits}f}"
    if len(finite) > 1:
        text += f" ({min(finite):.{digits}f}-{max(finite):.{digits}f})"
    if len(finite) < len(values):
        text += f", not reached in {len(values) - len(finite)}"
    return text


def plot(cells: dict[int, list[dict]], path: Path) -> None:
    """The shared archive's QD score and coverage against total real evaluations and
    against robot time, every cell overlaid (one colour per fleet size)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figure = Figure(figsize=(11, 7), layout="constrained")
    axes = figure.subplots(2, 2)
    colours = {1: "tab:blue", 2: "tab:orange", 4: "tab:green"}
    for robots, runs in sorted(cells.items()):
        for k, cell in enumerate(runs):
            rows = cell["rows"]
            evaluations = [int(r["evaluations"]) for r in rows]
            # The fleet's time: the latest any robot has reached (their clocks drift apart
            # by a few seconds; each row carries the judging robot's own).
            times = list(itertools.accumulate((float(r["robot_time_s"]) / 60 for r in rows), max))
            label = f"{robots} robot{'s' if robots > 1 else ''}" if k == 0 else None
            colour = colours.get(robots)
            for row, column in ((0, "qd_score"), (1, "coverage")):
                values = [float(r[column]) * (100 if column == "coverage" else 1) for r in rows]
                axes[row][0].plot(evaluations, values, color=colour, label=label, lw=1)
                axes[row][1].plot(times, values, color=colour, label=label, lw=1)
    for row, name in ((0, "shared archive's QD score"), (1, "shared archive's coverage (%)")):
        axes[row][0].set(xlabel="real evaluations, all robots", ylabel=name)
        axes[row][1].set(xlabel="simulated time, latest of the robots (min)", ylabel=name)
    axes[0][0].legend()
    figure.savefig(path, dpi=110)


def main() -> None:
    from scheduler.cli import parse_duration_s

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--duration", default="6m", help="simulated time per robot")
    parser.add_argument("--speed", default="2", help="every daemon's --speed")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-fleet")
    parser.add_argument("--set", action="append", help="a config key for every daemon")
    args = parser.parse_args()
    if 1 not in args.robots:
        parser.error("--robots must include 1: the single robot is the baseline")
    duration_s = parse_duration_s(args.duration)
    args.out.mkdir(parents=True, exist_ok=True)
    measured: dict[int, list[dict[str, float]]] = {n: [] for n in args.robots}
    every: dict[int, list[dict]] = {n: [] for n in args.robots}
    for seed in range(args.seeds):
        cells = {}
        for robots in sorted(args.robots):
            print(f"fleet of {robots}, seed {seed}: {args.duration} per robot at --speed "
                  f"{args.speed}", flush=True)  # fmt: skip
            cells[robots] = run_cell(robots, seed, args)
            print(f"  {len(cells[robots]['rows'])} executions judged in "
                  f"{cells[robots]['wall_s']:.0f} s wall", flush=True)  # fmt: skip
        for robots, cell in cells.items():
            measured[robots].append(_measure(cell, cells[1], duration_s))
            every[robots].append(cell)
    lines = [
        f"{args.duration} of simulated time per robot, --speed {args.speed}, seeds "
        f"0-{args.seeds - 1}; median (min-max); the 1-robot fleet of the same seed is the "
        "baseline.",
        "",
        "| robots | total evaluations | final QD score | final coverage | time to the "
        "baseline's final QD score (fraction of its time) | QD score at the baseline's "
        "evaluations / baseline's final | fleet speed (simulated s per wall s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for robots in sorted(args.robots):
        m = measured[robots]
        lines.append(
            f"| {robots} | {_summary([x['evaluations'] for x in m], 0)} | "
            f"{_summary([x['qd'] for x in m], 1)} | {_summary([x['coverage'] for x in m], 1)} % | "
            f"{_summary([x['time_fraction'] for x in m])} | "
            f"{_summary([x['equal_evals_ratio'] for x in m])} | "
            f"{_summary([x['speed'] for x in m])} |"
        )
    table = "\n".join(lines)
    (args.out / "fleet.md").write_text(table + "\n")
    plot(every, args.out / "fleet.png")
    print(table)
    print(f"wrote {args.out / 'fleet.md'} and {args.out / 'fleet.png'}")


if __name__ == "__main__":
    main()
