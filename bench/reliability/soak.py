"""Soak: a long RF-QD run at ``--speed max`` with learning on; does anything grow or slow?

One ``rfqd-rt run`` (concurrent schedule, its learner in a process of its own, the default
model) for ``--evaluations`` judged executions, as a user starts it. Every ``--every``
evaluations (read from the run's ``metrics.csv``) the daemon and its learner are sampled
from ``/proc``: resident memory, open file descriptors, threads. At the end it prints the
samples, each one's least-squares slope per 1,000 evaluations over the second half of the
run (once the replay buffer is full, memory must be flat), the checkpoint folder's and the
recording's sizes, and the evaluations per wall minute over the first and the last 500.

At ``--speed max`` a run goes no faster than its learner computes (the world waits for
each job's modelled cost): with the default model a retraining every 10 evaluations on
this 2-core machine holds the run near real time (measured: 170 evaluations in 37 wall
minutes), so 3,000 evaluations take hours. ``--set model.hidden_units=64 --set
model.max_epochs=10`` keeps learning on at a size that runs it in well under one.

The zones are wide (nothing but the budget ends the run) and the replay buffer is kept
small (``--buffer-capacity`` transitions, default 20,000: full after about a third of the
default run) so that the run shows what happens *beyond* what the buffer keeps.

    python -m bench.reliability.soak [--evaluations 3000] [--every 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.common import ROOT
from replay.run_directory import read_metrics


@dataclass(frozen=True)
class Sample:
    evaluations: int
    wall_s: float
    rss_mb: float  # daemon + learner
    fds: int
    threads: int


def free_endpoint() -> str:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


def family(pid: int) -> list[int]:
    """``pid`` and its descendants (the learner process and its spawn helper)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            status = (entry / "status").read_text()
        except OSError:
            continue
        ppid = next(int(line.split()[1]) for line in status.splitlines()
                    if line.startswith("PPid:"))  # fmt: skip
        children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        found.append(p)
        todo += children.get(p, [])
    return found


def resources(pids: list[int]) -> tuple[float, int, int]:
    rss_kb = fds = threads = 0
    for pid in pids:
        try:
            status = Path(f"/proc/{pid}/status").read_text()
            fds += len(os.listdir(f"/proc/{pid}/fd"))
        except OSError:
            continue
        for line in status.splitlines():
            if line.startswith("VmRSS:"):
                rss_kb += int(line.split()[1])
            elif line.startswith("Threads:"):
                threads += int(line.split()[1])
    return rss_kb / 1024, fds, threads


def evaluations_in(metrics: Path) -> int:
    if not metrics.exists():
        return 0
    try:
        rows = read_metrics(metrics)
    except (OSError, ValueError):
        return 0  # caught mid-write: next time
    return int(rows[-1]["evaluations"]) if rows else 0


def folder_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def slope_per_1000(samples: list[Sample], field: str) -> float:
    half = samples[len(samples) // 2 :]
    if len(half) < 2:
        return float("nan")
    x = np.array([s.evaluations for s in half], dtype=float)
    y = np.array([getattr(s, field) for s in half], dtype=float)
    return float(np.polyfit(x, y, 1)[0] * 1000)


def rate_per_min(samples: list[Sample], lo: int, hi: int) -> float:
    """Evaluations per wall minute between the samples nearest ``lo`` and ``hi``."""
    a = min(samples, key=lambda s: abs(s.evaluations - lo))
    b = min(samples, key=lambda s: abs(s.evaluations - hi))
    return (b.evaluations - a.evaluations) / max(b.wall_s - a.wall_s, 1e-9) * 60


def soak(
    evaluations: int, every: int, seed: int, buffer_capacity: int, run_dir: Path,
    overrides: list[str],
) -> None:  # fmt: skip
    args = [
        sys.executable, "-m", "scheduler.cli", "run", "--speed", "max", "--seed", str(seed),
        "--evaluations", str(evaluations), "--run-dir", str(run_dir),
        "--set", "zones.exploration_radius_m=50", "--set", "zones.recovery_radius_m=100",
        "--set", f"model.buffer_capacity={buffer_capacity}",
        "--set", f'bus.listen=["{free_endpoint()}"]',
        *[a for o in overrides for a in ("--set", o)],
    ]  # fmt: skip
    started = time.monotonic()
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    errors = (run_dir.parent / f"{run_dir.name}-stderr.txt").open("w+")  # a pipe could fill
    process = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=errors)
    samples: list[Sample] = []
    next_at = 0
    print(f"{'evals':>6} {'wall s':>8} {'RSS MB':>8} {'fds':>5} {'threads':>7}", flush=True)
    while process.poll() is None:
        time.sleep(1.0)
        done = evaluations_in(run_dir / "metrics.csv")
        if done >= next_at:
            rss, fds, threads = resources(family(process.pid))
            sample = Sample(done, time.monotonic() - started, rss, fds, threads)
            samples.append(sample)
            print(f"{done:6d} {sample.wall_s:8.0f} {rss:8.0f} {fds:5d} {threads:7d}", flush=True)
            next_at = (done // every + 1) * every
    wall_s = time.monotonic() - started
    if process.returncode != 0:
        errors.seek(0)
        print(f"the run failed (exit {process.returncode}):\n{errors.read()[-2000:]}")
        return
    done = evaluations_in(run_dir / "metrics.csv")
    executions = len(read_metrics(run_dir / "metrics.csv"))
    print(f"\n{done} evaluations in {wall_s / 60:.1f} wall min "
          f"(startup included), {executions} executions")  # fmt: skip
    for field, unit in (("rss_mb", "MB"), ("fds", "fds"), ("threads", "threads")):
        print(f"slope of {field} over the second half: "
              f"{slope_per_1000(samples, field):+.2f} {unit} per 1000 evaluations")  # fmt: skip
    checkpoint = run_dir / "checkpoint"
    recordings = sorted(run_dir.glob("run*.mcap"))
    print(f"checkpoint folder {folder_mb(checkpoint):.1f} MB; recording "
          f"{sum(p.stat().st_size for p in recordings) / 1e6:.1f} MB "
          f"({len(recordings)} segment(s))")  # fmt: skip
    if done >= 1000:
        first = rate_per_min(samples, 0, 500)
        last = rate_per_min(samples, done - 500, done)
        print(f"evaluations per wall minute: first 500 {first:.0f}, last 500 {last:.0f} "
              f"(ratio last/first {last / first:.2f})")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--evaluations", type=int, default=3000)
    parser.add_argument("--every", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--buffer-capacity", type=int, default=20_000)
    parser.add_argument("--run-dir", type=Path, help="keep the run here (default: a temp dir)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for the run (repeatable)")  # fmt: skip
    args = parser.parse_args()
    if args.run_dir is not None:
        soak(args.evaluations, args.every, args.seed, args.buffer_capacity, args.run_dir,
             args.set)  # fmt: skip
        return
    with tempfile.TemporaryDirectory(prefix="rfqd-soak-") as tmp:
        soak(args.evaluations, args.every, args.seed, args.buffer_capacity, Path(tmp) / "run",
             args.set)  # fmt: skip


if __name__ == "__main__":
    main()
