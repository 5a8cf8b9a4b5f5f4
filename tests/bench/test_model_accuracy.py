"""bench/diagnostics/model_accuracy.py --independent-at: a run's picks judged by ensembles that
did not choose them, on the data the run's model had (a tiny recorded run)."""

from __future__ import annotations

import numpy as np
import pytest

from replay.prediction_accuracy import model_picks
from replay.run_directory import RunDirectory
from scheduler.simulated_run import run_simulated_session
from tests.helpers import bench_module, small_rfqd_config


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):  # type: ignore[no-untyped-def]
    path = tmp_path_factory.mktemp("run") / "r"
    config = small_rfqd_config("run.evaluations=12", "run.seed=3")
    run_simulated_session(config, run_dir=RunDirectory.at(path))
    bench = bench_module("model_accuracy")
    return bench, bench.recorded_learning(path)


def test_the_data_is_what_the_live_model_was_trained_on(recorded) -> None:  # type: ignore[no-untyped-def]
    _bench, learning = recorded
    assert len(learning.transitions) == len(learning.episodes) == 12
    _version, rows = max(learning.trained_on.items())
    data = learning.data(rows)
    assert len(data.states) == rows
    first = next(iter(learning.transitions.values()))
    np.testing.assert_array_equal(data.states[: len(first.states)], first.states)
    # The run's buffer had that many rows when this version was trained: every execution
    # before it contributed all of its transitions, in order.
    counts = np.cumsum([len(t.states) for t in learning.transitions.values()])
    assert rows in counts


def test_the_picks_are_judged_by_the_run_and_by_a_fresh_ensemble(recorded) -> None:  # type: ignore[no-untyped-def]
    bench, learning = recorded
    picks = model_picks(learning.episodes[i] for i in sorted(learning.episodes))
    assert len(picks) >= 2
    at = int(picks[0]["index"])
    rows = bench.judge_independently(learning, at, 100, [0], warm_chain=4)
    run, fresh, warm = rows
    assert run["picks"] == fresh["picks"] == warm["picks"] == len(picks)
    errors = [np.linalg.norm(np.subtract(p["descriptor_m"], p["predicted_descriptor_m"]))
              for p in picks]  # fmt: skip
    assert run["error_m"] == pytest.approx(float(np.median(errors)))
    assert fresh["name"].startswith("afresh, seed 0")
    for row in (fresh, warm):
        assert row["error_m"] > 0
        assert row["disagreement_m"] > 0
        assert np.isfinite(row["ratio"])
        assert row["near"]["picks"] <= row["picks"]


def test_bad_starting_points_are_refused_by_name(recorded) -> None:  # type: ignore[no-untyped-def]
    bench, learning = recorded
    with pytest.raises(ValueError, match="execution 99: not in the recording"):
        bench.judge_independently(learning, 99, 10, [0])
    with pytest.raises(ValueError, match="execution 0: no model was live"):
        bench.judge_independently(learning, 0, 10, [0])


def test_rank_correlation() -> None:
    bench = bench_module("model_accuracy")
    x = np.array([0.1, 0.4, 0.2, 0.3])
    assert bench.rank_correlation(x, 2 * x + 1) == pytest.approx(1.0)
    assert bench.rank_correlation(x, -x) == pytest.approx(-1.0)


def test_the_direct_surrogate_learns_a_descriptor_from_the_genotype() -> None:
    bench = bench_module("model_accuracy")
    rng = np.random.default_rng(0)
    genotypes = rng.random((240, 24))

    def descriptor(g: np.ndarray) -> np.ndarray:  # two genes decide where it walks
        return np.stack([0.3 * g[:, 0] - 0.15, 0.2 * g[:, 5] - 0.1], axis=1)

    surrogate = bench.train_direct_surrogate(genotypes[:200], descriptor(genotypes[:200]), seed=0)
    predicted, spread = surrogate.predict(genotypes[200:])
    assert predicted.shape == (40, 2)
    assert spread.shape == (40,)
    assert np.all(spread > 0)
    error = np.linalg.norm(predicted - descriptor(genotypes[200:]), axis=1)
    constant = np.linalg.norm(
        descriptor(genotypes[:200]).mean(0) - descriptor(genotypes[200:]), axis=1
    )
    assert np.median(error) < 0.3 * np.median(constant)


def test_the_direct_surrogate_refuses_too_little_data_by_name() -> None:
    bench = bench_module("model_accuracy")
    with pytest.raises(ValueError, match="needs at least 2 executions"):
        bench.train_direct_surrogate(np.zeros((1, 24)), np.zeros((1, 2)), seed=0)
    with pytest.raises(ValueError, match="0 genotypes"):  # what a run's first pick has
        bench.train_direct_surrogate(np.zeros((0, 24)), np.zeros((0, 2)), seed=0)
    with pytest.raises(ValueError, match=r"descriptors \(m, 2\)"):
        bench.train_direct_surrogate(np.zeros((5, 24)), np.zeros((5, 3)), seed=0)


def test_the_picks_are_judged_by_the_direct_surrogate_too(recorded) -> None:  # type: ignore[no-untyped-def]
    bench, learning = recorded
    picks = model_picks(learning.episodes[i] for i in sorted(learning.episodes))
    at = int(picks[0]["index"])
    run, direct = bench.judge_independently(learning, at, 100, [], direct=True)
    completed = sum(
        1 for i, e in learning.episodes.items() if i < at and e["outcome"] == "completed"
    )
    assert direct["name"] == f"direct genotype -> descriptor ({completed} executions)"
    assert direct["picks"] == run["picks"] == len(picks)
    assert direct["error_m"] > 0
    assert direct["disagreement_m"] > 0
    assert np.isfinite(direct["ratio"])


def test_fresh_ensembles_take_model_overrides_typed_and_refuse_other_keys(recorded) -> None:  # type: ignore[no-untyped-def]
    bench, learning = recorded
    model = learning.config.model
    changed = bench.overridden_model(model, ["model.turn_augment=true", "model.max_epochs=3"])
    assert (changed.turn_augment, changed.max_epochs) == (True, 3)
    assert changed.hidden_units == model.hidden_units  # the rest is the run's
    assert bench.overridden_model(model, []) is model
    with pytest.raises(ValueError, match=r"only model\.KEY=VALUE"):
        bench.overridden_model(model, ["run.seed=2"])
    with pytest.raises(ValueError, match="max_epochs"):
        bench.overridden_model(model, ["model.max_epochs=0"])
    picks = model_picks(learning.episodes[i] for i in sorted(learning.episodes))
    at = int(picks[0]["index"])
    plain, turned = (
        bench.judge_independently(learning, at, 100, [0], model_overrides=overrides)[1]
        for overrides in ([], ["model.turn_augment=true"])
    )
    assert plain["picks"] == turned["picks"]
    assert plain["error_m"] != turned["error_m"]  # trained on other data
