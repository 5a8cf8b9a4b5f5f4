"""rfqd_rt.archive: the unstructured archive's rules, queries, metrics and validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rfqd_rt.archive import AddStatus, UnstructuredArchive

G = np.zeros(3)


def archive(l: float = 0.1, k: int = 15, eps: float = 0.1, **kw) -> UnstructuredArchive:  # noqa: E741
    return UnstructuredArchive(l=l, k=k, eps=eps, descriptor_dim=2, genotype_dim=3, **kw)


def snapshot(a: UnstructuredArchive) -> dict:
    s = a.state()
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in s.items()}


def test_first_add_is_added() -> None:
    a = archive()
    result = a.add(G, -1.0, [0.3, 0.2])
    assert result.status is AddStatus.ADDED
    assert (result.index, result.id) == (0, 0)
    assert len(a) == 1


def test_strictly_farther_than_l_is_a_new_niche() -> None:
    a = archive(l=0.1)
    a.add(G, -1.0, [0.0, 0.0])
    assert a.add(G, -3.0, [0.1000001, 0.0]).status is AddStatus.ADDED


def test_exactly_l_away_competes_with_its_neighbour() -> None:
    a = archive(l=0.1)
    a.add(G, -1.0, [0.0, 0.0])
    assert a.add(G, -2.0, [0.1, 0.0]).status is AddStatus.REJECTED  # worse: loses
    result = a.add(G + 1, -0.5, [0.1, 0.0])  # better: takes its place
    assert result.status is AddStatus.REPLACED
    assert result.replaced_id == 0
    assert len(a) == 1
    np.testing.assert_array_equal(a.descriptors[0], [0.1, 0.0])
    assert a.fitnesses[0] == -0.5


def test_closer_than_one_minus_eps_l_to_two_elites_is_rejected_even_if_better() -> None:
    a = archive(l=0.1, eps=0.1)
    a.add(G, -3.0, [0.0, 0.0])
    a.add(G, -3.0, [0.15, 0.0])
    # 0.075 from both: within l of the nearest, and the second nearest is < 0.09.
    result = a.add(G, 0.0, [0.075, 0.0])
    assert result.status is AddStatus.REJECTED
    assert len(a) == 2


def crowd() -> UnstructuredArchive:
    """An elite E at (0.1, 0) and the elite nn at the origin (l = 0.095, k = 1)."""
    a = archive(l=0.095, k=1, eps=0.1)
    a.add(G, -3.0, [0.1, 0.0])  # E, id 0
    a.add(G, -2.0, [0.0, 0.0])  # nn, id 1: 0.1 > l from E
    return a


def test_better_and_more_novel_neighbour_replaces() -> None:
    a = crowd()
    # 0.02 from nn, 0.12 from E (>= (1 - eps) l): competes with nn; novelty 0.12 > 0.1.
    result = a.add(G + 0.5, -1.5, [-0.02, 0.0])
    assert result.status is AddStatus.REPLACED
    assert result.replaced_id == 1
    assert len(a) == 2
    assert a.fitnesses[result.index] == -1.5


def test_worse_and_less_novel_neighbour_is_rejected() -> None:
    a = crowd()
    assert a.add(G, -2.5, [0.01, 0.0]).status is AddStatus.REJECTED  # novelty 0.09 < 0.1
    assert a.add(G, -2.5, [-0.02, 0.0]).status is AddStatus.REJECTED  # worse beyond eps


def test_cross_term_is_the_cpp_form() -> None:
    a = crowd()
    # f = -2.1 is within eps of f_nn = -2 and novelty 0.12 beats 0.1:
    # C++:    (f - f_nn)|n_nn| = -0.01 > -(n - n_nn)|f_nn| = -0.04     -> replace
    # Python port, -(n - n_nn * |f_nn|) = +0.08                       -> would reject
    assert a.add(G, -2.1, [-0.02, 0.0]).status is AddStatus.REPLACED
    b = crowd()
    # Novelty 0.101 barely beats 0.1: -0.01 > -(0.001)(2) = -0.002 fails -> reject.
    assert b.add(G, -2.1, [-0.001, 0.0]).status is AddStatus.REJECTED


def test_lone_elite_is_replaced_only_by_strictly_better_fitness() -> None:
    a = archive(l=0.1)
    a.add(G, -1.0, [0.0, 0.0])
    assert a.add(G, -1.0, [0.05, 0.0]).status is AddStatus.REJECTED
    assert a.add(G, -0.9, [0.05, 0.0]).status is AddStatus.REPLACED


def test_update_moves_an_entry_and_keeps_its_id() -> None:
    a = archive(l=0.1)
    first = a.add(np.full(3, 0.7), -1.0, [0.0, 0.0])
    a.add(G, -1.0, [0.5, 0.5])
    result = a.update(first.index, -0.2, [-0.4, 0.3])
    assert result.status is AddStatus.KEPT
    assert result.id == first.id
    i = a.index_of(first.id)
    np.testing.assert_array_equal(a.descriptors[i], [-0.4, 0.3])
    np.testing.assert_array_equal(a.genotypes[i], np.full(3, 0.7))
    assert a.fitnesses[i] == -0.2
    assert len(a) == 2


def test_update_can_drop_an_entry() -> None:
    a = archive(l=0.1, eps=0.1)
    a.add(G, -0.1, [0.0, 0.0])
    a.add(G, -0.1, [0.15, 0.0])
    moving = a.add(G, -1.0, [0.5, 0.5])
    result = a.update(moving.index, -0.5, [0.075, 0.0])  # into the crowded gap
    assert result.status is AddStatus.REJECTED
    assert len(a) == 2
    with pytest.raises(KeyError):
        a.index_of(moving.id)


def test_update_can_replace_a_neighbour() -> None:
    a = archive(l=0.1)
    target = a.add(G, -2.0, [0.0, 0.0])
    moving = a.add(G + 1, -1.0, [0.5, 0.5])
    result = a.update(moving.index, -0.5, [0.02, 0.0])
    assert result.status is AddStatus.REPLACED
    assert result.replaced_id == target.id
    assert result.id == moving.id
    assert len(a) == 1


def test_remove_moves_the_last_entry_into_the_hole() -> None:
    a = archive(l=0.01)
    for i in range(4):
        a.add(np.full(3, i / 10), -float(i), [i, 0.0])
    a.remove(1)
    assert len(a) == 3
    assert a.ids.tolist() == [0, 3, 2]
    np.testing.assert_array_equal(a.descriptors[1], [3.0, 0.0])
    with pytest.raises(IndexError):
        a.remove(3)


def test_nearest_and_sample() -> None:
    a = archive(l=0.01)
    for x in (0.0, 1.0, 2.0, 3.0):
        a.add(G, -1.0, [x, 0.0])
    assert a.nearest([2.2, 0.0], 3).tolist() == [2, 3, 1]
    assert a.nearest([2.2, 0.0], 10).tolist() == [2, 3, 1, 0]
    rng = np.random.default_rng(0)
    draws = a.sample(4000, rng)
    assert set(draws.tolist()) == {0, 1, 2, 3}
    np.testing.assert_allclose(np.bincount(draws) / 4000, 0.25, atol=0.03)
    with pytest.raises(ValueError, match="empty archive"):
        archive().sample(1, rng)


@settings(max_examples=40, deadline=None)
@given(
    elites=arrays(np.float64, st.tuples(st.integers(1, 40), st.just(2)), elements=st.floats(-1, 1)),
    queries=arrays(
        np.float64, st.tuples(st.integers(1, 10), st.just(2)), elements=st.floats(-1, 1)
    ),
    k=st.integers(1, 20),
)
def test_batch_novelty_matches_brute_force(elites: np.ndarray, queries: np.ndarray, k: int) -> None:
    a = UnstructuredArchive(l=1e-9, k=k, eps=0.0, descriptor_dim=2, genotype_dim=3)
    for d in elites:
        a.add(G, -1.0, d)
    stored = a.descriptors
    dist = np.linalg.norm(queries[:, None, :] - stored[None, :, :], axis=2)
    kk = min(k, len(stored))
    expected = np.sort(dist, axis=1)[:, :kk].mean(axis=1)
    np.testing.assert_allclose(a.novelty(queries), expected, atol=1e-12)


def test_novelty_against_an_empty_archive_is_infinite() -> None:
    assert np.all(np.isinf(archive().novelty(np.zeros((3, 2)))))


def test_metrics_on_a_hand_made_archive() -> None:
    # 4 x 4 grid over [-1, 1]: cells of 0.5.
    a = archive(l=0.01, grid_low=-1.0, grid_high=1.0, grid_cells=4)
    a.add(G, -1.0, [-0.9, -0.9])  # cell (0, 0)
    a.add(G, -0.5, [-0.8, -0.8])  # same cell
    a.add(G, -2.0, [0.6, 0.1])  # cell (3, 2)
    a.add(G, 0.0, [5.0, 5.0])  # outside the grid: counts in size, not coverage
    m = a.metrics()
    assert m.size == 4
    assert m.coverage == pytest.approx(2 / 16)
    assert m.max_fitness == 0.0
    assert m.mean_fitness == pytest.approx(-3.5 / 4)
    assert m.qd_score == pytest.approx(4 * math.pi - 3.5)


def test_metrics_of_an_empty_archive() -> None:
    m = archive().metrics()
    assert (m.size, m.coverage, m.qd_score) == (0, 0.0, 0.0)
    assert math.isnan(m.max_fitness)


@pytest.mark.parametrize(
    ("genotype", "fitness", "descriptor", "message"),
    [
        (np.zeros(4), -1.0, [0.0, 0.0], r"genotype: shape \(4,\), must be \(3,\)"),
        (np.full(3, np.nan), -1.0, [0.0, 0.0], "genotype: contains NaN"),
        (G, math.nan, [0.0, 0.0], "fitness = nan: must be finite"),
        (G, math.inf, [0.0, 0.0], "fitness = inf: must be finite"),
        (G, "bad", [0.0, 0.0], "fitness = 'bad': must be a number"),
        (G, -1.0, [0.0], r"descriptor: shape \(1,\), must be \(2,\)"),
        (G, -1.0, [0.0, math.inf], "descriptor: contains NaN or infinite"),
    ],
)
def test_bad_input_raises_and_leaves_the_archive_untouched(
    genotype, fitness, descriptor, message
) -> None:
    a = archive()
    a.add(G, -1.0, [0.0, 0.0])
    a.add(G, -1.0, [0.5, 0.0])
    before = snapshot(a)
    with pytest.raises(ValueError, match=message):
        a.add(genotype, fitness, descriptor)
    assert snapshot(a) == before
    if genotype is G:  # update takes no genotype; the rest must be checked before removal
        with pytest.raises(ValueError, match=message):
            a.update(0, fitness, descriptor)
        assert snapshot(a) == before


def test_fitness_above_zero_is_accepted() -> None:
    assert archive().add(G, 0.5, [0.0, 0.0]).kept


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"l": 0.0}, "l = 0.0"),
        ({"l": math.nan}, "l = nan"),
        ({"k": 0}, "k = 0"),
        ({"eps": 1.0}, r"eps = 1.0: must be in \[0, 1\)"),
        ({"grid_low": 1.0, "grid_high": 0.0}, "need low < high"),
        ({"grid_cells": 0}, "grid_cells = 0"),
    ],
)
def test_bad_parameters(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        archive(**kwargs)


def test_state_round_trip() -> None:
    a = archive(l=0.05)
    rng = np.random.default_rng(1)
    for _ in range(200):
        a.add(rng.random(3), -rng.random() * 3, rng.uniform(-0.5, 0.5, 2))
    b = UnstructuredArchive.from_state(a.state())
    assert snapshot(a) == snapshot(b)
    candidate = (rng.random(3), -0.1, rng.uniform(-0.5, 0.5, 2))
    assert a.add(*candidate) == b.add(*candidate)


def test_array_views_are_read_only() -> None:
    a = archive()
    a.add(G, -1.0, [0.0, 0.0])
    with pytest.raises(ValueError, match="read-only"):
        a.fitnesses[0] = 0.0


def test_capacity_grows() -> None:
    a = archive(l=1e-6, capacity=2)
    for i in range(50):
        a.add(G, -1.0, [i, 0.0])
    assert len(a) == 50
    assert a.descriptors[49, 0] == 49


def test_extras_travel_with_their_entry() -> None:
    a = archive(l=0.1, extra_dim=1)
    a.add(G, -1.0, [0.0, 0.0], [0.5])
    a.add(G, -1.0, [0.5, 0.0], [0.7])
    a.add(G, -1.0, [1.0, 0.0], [0.9])
    a.remove(0)  # the last entry moves into row 0, with its payload
    assert a.extras[:, 0].tolist() == [0.9, 0.7]
    result = a.add(G, -0.1, [0.52, 0.0], [0.3])  # replaces the elite at 0.5
    assert result.status is AddStatus.REPLACED
    assert a.extras[result.index, 0] == 0.3
    moved = a.update(0, -1.0, [-0.6, 0.0])  # keeps its payload unless given a new one
    assert a.extras[moved.index, 0] == 0.9
    again = a.update(moved.index, -1.0, [-0.6, 0.1], [1.5])
    assert a.extras[again.index, 0] == 1.5
    b = UnstructuredArchive.from_state(a.state())
    np.testing.assert_array_equal(b.extras, a.extras)


def test_extras_are_required_and_validated() -> None:
    a = archive(extra_dim=2)
    with pytest.raises(ValueError, match="carries 2 numbers per entry"):
        a.add(G, -1.0, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"extra: shape \(1,\), must be \(2,\)"):
        a.add(G, -1.0, [0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match="extra: contains NaN"):
        a.add(G, -1.0, [0.0, 0.0], [1.0, np.nan])
    assert len(a) == 0
    with pytest.raises(ValueError, match="extra_dim"):
        archive(extra_dim=-1)
