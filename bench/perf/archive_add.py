"""Mean time of UnstructuredArchive.add at 1k, 5k and 20k elites.

Each archive is restored at its size from a jittered lattice of elites spaced more than l
apart (filling one by random adds would spend minutes on rejections), then timed on 2,000
fresh random candidates over the same area: a mix of new niches, competitions and
rejections, as in a run; the archive drifts by at most a few percent during the timing.
Prints the median over 5 runs of the mean add time.

    python -m bench.perf.archive_add
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from bench.common import argument_parser
from rfqd_rt.archive import UnstructuredArchive

L_M = 0.045


def lattice_archive(size: int, rng: np.random.Generator) -> tuple[UnstructuredArchive, float]:
    side = math.ceil(math.sqrt(size))
    spacing = 1.2 * L_M
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), axis=-1).reshape(-1, 2)[:size]
    descriptors = (grid - side / 2) * spacing + rng.uniform(-0.05, 0.05, (size, 2)) * L_M
    empty = UnstructuredArchive(l=L_M, k=15, eps=0.1, descriptor_dim=2, genotype_dim=24)
    state = empty.state() | {
        "genotypes": rng.random((size, 24)),
        "fitnesses": -rng.random(size) * math.pi,
        "descriptors": descriptors,
        "ids": np.arange(size),
        "extras": np.empty((size, 0)),
        "next_id": size,
    }
    return UnstructuredArchive.from_state(state), side * spacing / 2


def mean_add_s(size: int, seed: int, adds: int = 2000) -> float:
    rng = np.random.default_rng(seed)
    archive, half = lattice_archive(size, rng)
    candidates = [
        (rng.random(24), -rng.random() * math.pi, rng.uniform(-half, half, 2)) for _ in range(adds)
    ]
    start = time.perf_counter()
    for genotype, fitness, descriptor in candidates:
        archive.add(genotype, fitness, descriptor)
    elapsed = time.perf_counter() - start
    assert abs(len(archive) - size) < 0.1 * size
    return elapsed / adds


def main() -> None:
    parser = argument_parser(__doc__)
    parser.add_argument("--sizes", nargs="+", type=int, default=[1_000, 5_000, 20_000])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print("UnstructuredArchive.add, l = 4.5 cm, k = 15, 2-D descriptors, 24-D genotypes")
    for size in args.sizes:
        runs = [mean_add_s(size, seed) * 1e6 for seed in range(args.repeats)]
        print(
            f"  {size:6d} elites: mean add {statistics.median(runs):6.1f} us "
            f"({args.repeats} runs: {', '.join(f'{r:.1f}' for r in runs)})"
        )


if __name__ == "__main__":
    main()
