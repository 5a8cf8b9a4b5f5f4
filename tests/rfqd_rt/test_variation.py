"""rfqd_rt.variation: Iso+LineDD geometry, bounds, spread and seeding."""

from __future__ import annotations

import numpy as np
import pytest

from rfqd_rt.variation import iso_line_dd


def test_without_isotropic_noise_offspring_lie_on_the_line_through_the_parents() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0.3, 0.7, (500, 24))
    b = rng.uniform(0.3, 0.7, (500, 24))
    x = iso_line_dd(a, b, rng, sigma_iso=0.0, sigma_line=0.2)
    direction = b - a
    t = ((x - a) * direction).sum(axis=1) / (direction * direction).sum(axis=1)
    np.testing.assert_allclose(x, a + t[:, None] * direction, atol=1e-12)
    assert np.std(t) == pytest.approx(0.2, rel=0.15)


def test_bounds_are_respected() -> None:
    rng = np.random.default_rng(1)
    a = rng.random((1000, 24))
    b = rng.random((1000, 24))
    x = iso_line_dd(a, b, rng, sigma_iso=0.5, sigma_line=3.0)
    assert x.min() >= 0.0
    assert x.max() <= 1.0
    assert np.any(x == 0.0)
    assert np.any(x == 1.0)
    y = iso_line_dd(a, b, rng, sigma_iso=0.5, low=-1.0, high=2.0)
    assert y.min() >= -1.0
    assert y.max() <= 2.0


def test_isotropic_spread_matches_sigma_iso() -> None:
    rng = np.random.default_rng(2)
    a = np.full((4000, 24), 0.5)
    x = iso_line_dd(a, a, rng, sigma_iso=0.01, sigma_line=0.2)  # a == b: no line step
    steps = x - a
    np.testing.assert_allclose(steps.std(axis=0), 0.01, rtol=0.06)
    np.testing.assert_allclose(steps.mean(axis=0), 0.0, atol=0.001)


def test_one_line_scalar_per_offspring() -> None:
    rng = np.random.default_rng(3)
    a = np.zeros((2000, 2)) + 0.2
    b = np.zeros((2000, 2)) + 0.2
    b[:, 0] += 0.4
    b[:, 1] += 0.2
    x = iso_line_dd(a, b, rng, sigma_iso=0.0, sigma_line=0.2)
    t0 = (x[:, 0] - 0.2) / 0.4
    t1 = (x[:, 1] - 0.2) / 0.2
    unclipped = (x > 0.0).all(axis=1) & (x < 1.0).all(axis=1)
    np.testing.assert_allclose(t0[unclipped], t1[unclipped], atol=1e-12)


def test_same_seed_same_batch() -> None:
    a = np.random.default_rng(4).random((8, 24))
    b = np.random.default_rng(5).random((8, 24))
    one = iso_line_dd(a, b, np.random.default_rng(9))
    two = iso_line_dd(a, b, np.random.default_rng(9))
    np.testing.assert_array_equal(one, two)
    assert not np.array_equal(one, iso_line_dd(a, b, np.random.default_rng(10)))


@pytest.mark.parametrize(
    ("a", "b", "kwargs", "message"),
    [
        (np.zeros((2, 3)), np.zeros((2, 4)), {}, "shapes"),
        (np.zeros(3), np.zeros(3), {}, "shapes"),
        (np.full((1, 3), np.nan), np.zeros((1, 3)), {}, "NaN"),
        (np.zeros((1, 3)), np.zeros((1, 3)), {"sigma_iso": -1.0}, "sigma_iso"),
        (np.zeros((1, 3)), np.zeros((1, 3)), {"low": 1.0, "high": 0.0}, "low < high"),
    ],
)
def test_bad_input(a, b, kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        iso_line_dd(a, b, np.random.default_rng(), **kwargs)
