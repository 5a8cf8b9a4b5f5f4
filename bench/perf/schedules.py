"""The paper's training penalty, there (sequential) and gone (concurrent): whole CLI runs.

Runs ``rfqd-rt run`` as a user does (a daemon and its learner process, ``--speed max``,
the learner's compute charged on the simulated clock), on the same seed and budget of
simulated time, and prints, per schedule: the compute scale K, the duty cycle (time
executing controllers / run time), executions per simulated hour, the model versions, and
the wall time of the run.

K is found first (unless ``--scale`` gives it) by bisection on sequential runs: the value
for which sequential RF-QD's duty cycle is the paper's 0.42 (about 600 executions of 5 s
in 2 h). Then both schedules run at that K.

    python -m bench.perf.schedules [--duration 30m] [--seed 7] [--scale K] [--target 0.42]
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT
from scheduler.cli import parse_duration_s


def run(schedule: str, scale: float, duration_s: float, seed: int, folder: Path) -> dict:
    """One run; its metrics.csv reduced to the figures of the table."""
    run_dir = folder / f"{schedule}-k{scale:.3f}-s{seed}-{len(list(folder.iterdir()))}"
    started = time.perf_counter()
    result = subprocess.run(
        [sys.executable, "-m", "scheduler.cli", "run", "--speed", "max", "--seed", str(seed),
         "--schedule", schedule, "--duration", str(duration_s), "--run-dir", str(run_dir),
         "--set", 'bus.listen=["tcp/127.0.0.1:0"]', "--set", f"learner.compute_scale={scale}",
         "--set", "recording.mcap=false"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    wall = time.perf_counter() - started
    if result.returncode != 0:
        raise SystemExit(f"{schedule} K={scale}: exit {result.returncode}\n{result.stderr}")
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    executing = sum(float(r["end_s"]) - float(r["start_s"]) for r in rows)
    run_time = float(rows[-1]["run_time_s"]) if rows else duration_s
    last = result.stdout.strip().splitlines()[-1]
    return {
        "schedule": schedule, "K": scale, "executions": len(rows),
        "duty": executing / run_time, "per_hour": 3600.0 * len(rows) / run_time,
        "models": int(rows[-1]["model_version"]) if rows else 0, "wall_s": wall,
        "run_time_s": run_time, "last": last,
    }  # fmt: skip


def find_scale(target: float, duration_s: float, seed: int, folder: Path) -> float:
    """K for which the sequential duty cycle is ``target`` (bisection on log K)."""
    low, high = 0.1, 100.0
    for step in range(7):
        middle = (low * high) ** 0.5
        duty = run("sequential", middle, duration_s, seed, folder)["duty"]
        print(f"  search {step + 1}: K = {middle:.3f} -> sequential duty {duty:.3f}", flush=True)
        if abs(duty - target) < 0.01:
            return middle
        low, high = (middle, high) if duty > target else (low, middle)
    return (low * high) ** 0.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=parse_duration_s, default=1800.0)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--scale", type=float, default=None, help="K (default: search)")
    parser.add_argument("--target", type=float, default=0.42, help="sequential duty for K")
    parser.add_argument("--repeats", type=int, default=1, help="runs per schedule (median)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="rfqd-schedules-") as tmp:
        folder = Path(tmp)
        scale = args.scale
        if scale is None:
            print(f"finding K for a sequential duty cycle of {args.target} "
                  f"({args.duration:.0f} s simulated, seed {args.seed})", flush=True)  # fmt: skip
            scale = find_scale(args.target, args.duration, args.seed, folder)
        results = {}
        for schedule in ("sequential", "concurrent"):
            runs = [run(schedule, scale, args.duration, args.seed + i, folder)
                    for i in range(args.repeats)]  # fmt: skip
            results[schedule] = {
                key: statistics.median(r[key] for r in runs)
                for key in ("executions", "duty", "per_hour", "models", "wall_s", "run_time_s")
            }
            print(f"  {schedule}: {runs[-1]['last']}", flush=True)
    print(f"\nrfqd-rt run --speed max, {args.duration:.0f} s of simulated time, "
          f"learner.compute_scale K = {scale:.3f}")  # fmt: skip
    print(
        "| schedule | K | duty cycle | executions | executions per simulated hour | "
        "model versions | wall time |"
    )
    print("|---|---|---|---|---|---|---|")
    for schedule, r in results.items():
        print(f"| {schedule} | {scale:.2f} | {r['duty']:.3f} | {r['executions']:.0f} | "
              f"{r['per_hour']:.0f} | {r['models']:.0f} | {r['wall_s']:.0f} s |")  # fmt: skip
    ratio = results["concurrent"]["per_hour"] / results["sequential"]["per_hour"]
    print(f"concurrent / sequential executions per hour: {ratio:.2f}x")


if __name__ == "__main__":
    main()
