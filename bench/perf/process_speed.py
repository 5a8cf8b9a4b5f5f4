"""How fast is the daemon as a user runs it? The whole `rfqd-rt` process, startup included.

For each variant (random, no-da, rfqd by default), ``--repeats`` times:

    rfqd-rt run --variant V --speed max --evaluations 40 --seed S

as a subprocess (its own port and run folder), timing from spawn to exit, and reading the
run's simulated time from its ``metrics.csv`` (the last execution's ``run_time_s``).
Prints, as medians over the repeats:

- whole-process speed: simulated seconds / wall seconds of the whole process (target:
  >= 20x for random and rfqd);
- startup to the first execution: when the first execution's line arrived, less one
  execution's wall time (the spacing of the first two lines) (target: <= 1.5 s for random);
- ``rfqd-rt --help`` (target: <= 0.3 s);
- the baseline, measured in the same call between the runs: the physics alone (one 5 s
  execution stepped in a plain loop, ``bench/perf/sim_speed.py``'s), and each variant's speed as
  a fraction of it. This host's speed varies between days by 2.5x (physics alone: 57x on
  2026-12-16, 22x on 2026-12-17), so a speed only means something next to its baseline.

    python -m bench.perf.process_speed [--repeats 3] [--evaluations 40]
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from bench.common import CLI, ROOT
from bench.perf.sim_speed import physics_only
from rfqd_rt.config import ExperimentConfig


def one_run(variant: str, evaluations: int, seed: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        argv = [
            *CLI, "run", "--variant", variant, "--speed", "max", "--evaluations",
            str(evaluations), "--seed", str(seed), "--run-dir", str(run_dir),
            "--set", 'bus.listen=["tcp/127.0.0.1:0"]',
        ]  # fmt: skip
        started = time.monotonic()
        process = subprocess.Popen(
            argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
        )
        eval_lines: list[float] = []
        assert process.stdout is not None
        for line in process.stdout:
            if line.startswith("eval "):
                eval_lines.append(time.monotonic() - started)
        process.wait()
        wall = time.monotonic() - started
        if process.returncode != 0:
            raise RuntimeError(f"{variant}: exit {process.returncode}: {process.stderr.read()}")  # type: ignore[union-attr]
        with (run_dir / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        simulated = float(rows[-1]["run_time_s"])
    one_execution = eval_lines[1] - eval_lines[0] if len(eval_lines) > 1 else 0.0
    return {
        "wall_s": wall,
        "simulated_s": simulated,
        "speed": simulated / wall,
        "first_execution_s": eval_lines[0] - one_execution if eval_lines else float("nan"),
    }


def help_wall_s() -> float:
    started = time.monotonic()
    subprocess.run([*CLI, "--help"], cwd=ROOT, check=True, capture_output=True)
    return time.monotonic() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--evaluations", type=int, default=40)
    parser.add_argument("--variants", nargs="+", default=["random", "no-da", "rfqd"])
    args = parser.parse_args()
    helps = [help_wall_s() for _ in range(max(3, args.repeats))]
    print(f"rfqd-rt --help: median {statistics.median(helps):.3f} s (target <= 0.3 s)")
    print(f"rfqd-rt run --speed max --evaluations {args.evaluations}, median of {args.repeats}:")
    print("| variant | whole-process speed (x real time) | wall (s) | simulated (s) | startup to "
          "the first execution (s) |")  # fmt: skip
    print("|---|---|---|---|---|")
    physics: list[float] = []
    rows = []
    for variant in args.variants:
        runs = []
        for seed in range(args.repeats):
            runs.append(one_run(variant, args.evaluations, seed))
            config = ExperimentConfig()  # the baseline, alongside: x real time
            physics.append(config.controller.execution_s / physics_only(config, seed))
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        rows.append((variant, med))
        row = (f"| {variant} | {med['speed']:.1f} | {med['wall_s']:.1f} | "
               f"{med['simulated_s']:.0f} | {med['first_execution_s']:.2f} |")  # fmt: skip
        print(row, flush=True)
    baseline = statistics.median(physics)
    print(f"physics alone (one 5 s execution, median of {len(physics)}, between the runs): "
          f"{baseline:.1f}x real time")  # fmt: skip
    for variant, med in rows:
        print(f"  {variant}: whole process = {med['speed'] / baseline:.2f} x the physics alone")


if __name__ == "__main__":
    main()
