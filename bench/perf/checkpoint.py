"""What a checkpoint after every execution costs, as the archives and the buffer grow.

For real archives of 100, 1,000 and 5,000 elites (the imagined archive as large), with the
replay buffer holding that many executions' transitions (50 each), times ``--writes``
(default 15) checkpoints, each after one more execution's transitions, with and without
fsync, and prints the median time, the state file's size and the bytes appended to the
transition log; plus the one-off cost of writing the model file (at a retraining).

    python -m bench.perf.checkpoint [--writes 15]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import numpy as np

from replay.buffer import TransitionBuffer
from replay.checkpoint import CheckpointWriter, RunProgress
from rfqd_rt.algorithm import RFQD
from rfqd_rt.archive import UnstructuredArchive
from rfqd_rt.config import parse_config
from rfqd_rt.model import ACTION_DIM, Transitions
from rfqd_rt.pose import Pose2D
from rfqd_rt.state import STATE_DIM

PER_EXECUTION = 50  # transitions of one 5 s execution at the model's 10 Hz


def fill(archive: UnstructuredArchive, n: int, rng: np.random.Generator) -> None:
    """``n`` elites on a grid wider than the archive's distance threshold (all accepted)."""
    side = int(np.ceil(np.sqrt(n)))
    spacing = archive.l * 1.2
    for i in range(n):
        descriptor = np.array([i % side, i // side]) * spacing
        extra = rng.normal(size=archive.extra_dim) if archive.extra_dim else None
        archive.add(rng.random(archive.genotype_dim), -rng.random(), descriptor, extra)


def execution(rng: np.random.Generator) -> Transitions:
    return Transitions(
        rng.normal(size=(PER_EXECUTION, STATE_DIM)), rng.normal(size=(PER_EXECUTION, ACTION_DIM)),
        rng.normal(size=(PER_EXECUTION, STATE_DIM)),
    )  # fmt: skip


def measure(elites: int, writes: int, *, fsync: bool) -> dict[str, float]:
    rng = np.random.default_rng(0)
    config = parse_config("", [])
    algorithm = RFQD(config)
    fill(algorithm.archive, elites, rng)
    assert algorithm.imagination is not None
    fill(algorithm.imagination.archive, elites, rng)
    buffer = TransitionBuffer(config.model.buffer_capacity)
    for e in range(elites):
        buffer.add(execution(rng), e)
    origin = Pose2D(0.0, 0.0, 0.0)
    progress = RunProgress(
        episodes=elites,
        preempted=0,
        run_time_s=0.0,
        frame_origin=origin,
        last_pose=origin,
        segment=1,
    )
    with tempfile.TemporaryDirectory() as tmp:
        writer = CheckpointWriter(Path(tmp), config, fsync=fsync)
        first = writer.write(algorithm, buffer, progress)  # the model file and the whole log
        times, sizes, rows = [], [], []
        for e in range(writes):
            buffer.add(execution(rng), elites + e)
            result = writer.write(algorithm, buffer, progress)
            times.append(result.duration_s)
            sizes.append(result.state_bytes)
            rows.append(result.log_rows_appended)
    return {
        "median_ms": statistics.median(times) * 1e3, "max_ms": max(times) * 1e3,
        "state_kb": statistics.median(sizes) / 1e3,
        "appended_kb": statistics.median(rows) * (1 + 2 * STATE_DIM + ACTION_DIM) * 8 / 1e3,
        "first_ms": first.duration_s * 1e3, "buffer": len(buffer),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--writes", type=int, default=15)
    args = parser.parse_args()
    print(f"checkpoint after one execution, median of {args.writes} writes")
    print("elites (real = imagined) | buffer transitions | fsync | median ms | max ms | "
          "state file kB | log appended kB | first write ms (model + whole log)")  # fmt: skip
    for elites in (100, 1000, 5000):
        for fsync in (False, True):
            r = measure(elites, args.writes, fsync=fsync)
            print(f"{elites:>24} | {r['buffer']:>18} | {'yes' if fsync else 'no':>5} | "
                  f"{r['median_ms']:>9.2f} | {r['max_ms']:>6.2f} | {r['state_kb']:>13.0f} | "
                  f"{r['appended_kb']:>15.1f} | {r['first_ms']:.0f}")  # fmt: skip


if __name__ == "__main__":
    main()
