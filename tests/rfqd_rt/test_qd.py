"""rfqd_rt.qd: the MAP-Elites ask/tell loop, its random baseline, and resuming."""

from __future__ import annotations

import numpy as np
import pytest

from rfqd_rt.archive import AddStatus
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.qd import MapElites, RandomControllers, make_archive


def fake_outcome(genotype: np.ndarray) -> tuple[float, np.ndarray]:
    """A stand-in task: descriptor and fitness as smooth functions of the genotype."""
    return -float(np.abs(genotype[:3] - 0.5).sum()), (genotype[3:5] - 0.5)


def run(loop: MapElites, n: int) -> list[np.ndarray]:
    asked = []
    for _ in range(n):
        g = loop.ask()
        asked.append(g)
        loop.tell(g, *fake_outcome(g), extra=[0.0])
    return asked


def test_initial_controllers_are_random_then_offspring_of_elites() -> None:
    loop = MapElites.from_config(ExperimentConfig(), np.random.default_rng(0))
    asked = run(loop, 10)
    assert loop.evaluations == 10
    assert len(loop.archive) >= 5
    offspring = loop.ask()
    # An Iso+LineDD child of two elites sits near the segment between elites, not anywhere.
    g = loop.archive.genotypes
    distance_to_elites = np.linalg.norm(g - offspring, axis=1).min()
    spread = np.linalg.norm(np.array(asked) - np.array(asked).mean(axis=0), axis=1).mean()
    assert distance_to_elites < 0.5 * spread


def test_tell_reports_the_archive_verdict() -> None:
    loop = MapElites.from_config(ExperimentConfig(), np.random.default_rng(1))
    g = loop.ask()
    assert loop.tell(g, -0.5, np.array([0.1, 0.1]), [0.2]).status is AddStatus.ADDED
    assert loop.tell(g, -2.0, np.array([0.1, 0.1]), [0.2]).status is AddStatus.REJECTED
    assert loop.archive.extras[0, 0] == 0.2  # the heading change travels with the elite
    assert loop.metrics().size == 1


def test_archive_grows_over_a_run() -> None:
    loop = MapElites.from_config(ExperimentConfig(), np.random.default_rng(2))
    run(loop, 300)
    assert len(loop.archive) > 30


def test_same_seed_same_run() -> None:
    a = run(MapElites.from_config(ExperimentConfig(), np.random.default_rng(3)), 40)
    b = run(MapElites.from_config(ExperimentConfig(), np.random.default_rng(3)), 40)
    np.testing.assert_array_equal(a, b)


def test_resume_from_state_continues_exactly() -> None:
    original = MapElites.from_config(ExperimentConfig(), np.random.default_rng(4))
    run(original, 25)
    resumed = MapElites.from_state(original.state())
    np.testing.assert_array_equal(run(original, 30), run(resumed, 30))
    assert original.evaluations == resumed.evaluations == 55
    np.testing.assert_array_equal(original.archive.descriptors, resumed.archive.descriptors)


def test_state_of_another_loop_is_refused() -> None:
    state = RandomControllers.from_config(ExperimentConfig(), np.random.default_rng()).state()
    with pytest.raises(ValueError, match="not of 'map-elites'"):
        MapElites.from_state(state)


def test_random_controllers_never_use_variation() -> None:
    loop = RandomControllers.from_config(ExperimentConfig(), np.random.default_rng(5))
    asked = np.array(run(loop, 200))
    # Uniform in [0, 1]: mean 1/2, variance 1/12 per gene.
    np.testing.assert_allclose(asked.mean(axis=0), 0.5, atol=0.07)
    np.testing.assert_allclose(asked.var(axis=0), 1 / 12, atol=0.025)
    assert len(loop.archive) > 0


def test_bad_genotype_is_refused_by_tell() -> None:
    loop = MapElites.from_config(ExperimentConfig(), np.random.default_rng())
    with pytest.raises(ValueError, match="outside"):
        loop.tell(np.full(24, 2.0), -1.0, np.zeros(2), [0.0])
    assert loop.evaluations == 0


def test_archive_follows_the_config() -> None:
    a = make_archive(ExperimentConfig())
    assert (a.l, a.k, a.eps) == (0.045, 15, 0.1)
    assert (a.grid_low, a.grid_high, a.grid_cells) == (-0.5, 0.5, 20)
