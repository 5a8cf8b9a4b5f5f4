"""bench/model_accuracy.py --independent-at: a run's picks judged by ensembles that did not
choose them, on the data the run's model had (a tiny recorded run)."""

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
