"""Speed of the ensemble: training time per epoch and imagined evaluations per second.

Both are put next to the machine's measured dense matmul throughput (torch, float32, the
same thread count), so the figures read as a fraction of what the hardware allows:

- the arithmetic of one imagined evaluation (5 s at 10 Hz: 50 steps through every member)
  and of one training step (forward, backward: about 3x the forward) are counted;
- the throughput is that of one large matmul, the best case for the hardware.

Targets (issue 4): >= 1,000 imagined evaluations per second for a batch of 256 on 4 members,
and training at more than half of the matmul throughput.

    python -m bench.perf.model [--repeats 5] [--transitions 20000]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import statistics
import time

import numpy as np
import torch

from rfqd_rt.config import ExperimentConfig
from rfqd_rt.model import INPUT_DIM, OUTPUT_DIM, ProbabilisticEnsemble, Transitions
from rfqd_rt.state import STATE_DIM


def matmul_gflops(size: int = 2048, repeats: int = 5) -> float:
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b  # warm up
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        runs.append(2 * size**3 / (time.perf_counter() - start) / 1e9)
    return statistics.median(runs)


def forward_flops(config: ExperimentConfig, rows: int, *, mean_only: bool = False) -> float:
    """FLOPs (2 per multiply-add) of one forward pass of every member over ``rows`` rows.

    Rollouts use the mean head only (``mean_only``); training uses both halves of the last layer.
    """
    m = config.model
    out = OUTPUT_DIM if mean_only else 2 * OUTPUT_DIM
    sizes = [INPUT_DIM] + [m.hidden_units] * m.hidden_layers + [out]
    per_row = sum(a * b for a, b in itertools.pairwise(sizes))
    return 2.0 * per_row * rows * m.members


def fake_transitions(n: int, rng: np.random.Generator) -> Transitions:
    states = rng.normal(size=(n, STATE_DIM)) * 0.1
    states[:, 3], states[:, 4] = 1.0, 0.0
    next_states = states + rng.normal(size=(n, STATE_DIM)) * 0.01
    next_states[:, 3], next_states[:, 4] = 1.0, 0.0
    return Transitions(states, rng.random((n, 24)), next_states)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--transitions", type=int, default=20_000)
    parser.add_argument("--batch", type=int, default=256, help="imagined candidates per rollout")
    args = parser.parse_args()
    config = ExperimentConfig()
    rng = np.random.default_rng(0)
    threads = torch.get_num_threads()
    peak = matmul_gflops()
    print(f"torch {torch.__version__}, {threads} threads; matmul 2048^2: {peak:.0f} GFLOP/s")
    m = config.model
    print(
        f"ensemble: {m.members} members x {m.hidden_layers} x {m.hidden_units}, "
        f"{INPUT_DIM} inputs, {OUTPUT_DIM} outputs (mean and log-variance)"
    )
    one_epoch = dataclasses.replace(config.model, max_epochs=1, patience=10**6)
    model = ProbabilisticEnsemble(one_epoch, config.controller, control_hz=config.robot.control_hz)
    data = fake_transitions(args.transitions, rng)
    model.train(data, rng)  # warm up
    epoch_s = [model.train(data, rng).duration_s for _ in range(args.repeats)]
    holdout = min(m.max_holdout, round(args.transitions * m.holdout_fraction))
    train_flops = 3 * forward_flops(config, args.transitions - holdout)  # forward + backward
    epoch = statistics.median(epoch_s)
    rate = train_flops / epoch / 1e9
    print(f"training: {args.transitions} transitions, batch {m.batch_size} per member")
    print(f"  epoch {epoch:.2f} s (runs: {', '.join(f'{x:.2f}' for x in epoch_s)})")
    print(f"  {rate:.0f} GFLOP/s = {rate / peak:.2f} of matmul (target > 0.5)")

    genotypes = rng.random((args.batch, 24))
    start = data.states[0]
    model.rollout(start, genotypes)  # warm up
    rates = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        model.rollout(start, genotypes)
        rates.append(args.batch / (time.perf_counter() - t0))
    evals = statistics.median(rates)
    per_eval = forward_flops(config, 1, mean_only=True) * model.steps
    print(f"imagination: {model.steps}-step rollouts, batch {args.batch}, {m.members} members")
    print(f"  {evals:.0f} imagined evaluations/s (runs: {', '.join(f'{x:.0f}' for x in rates)})")
    print(
        f"  target >= 1000; arithmetic bound at the matmul rate {peak * 1e9 / per_eval:.0f}/s; "
        f"achieved {evals * per_eval / 1e9 / peak:.2f} of matmul"
    )


if __name__ == "__main__":
    main()
