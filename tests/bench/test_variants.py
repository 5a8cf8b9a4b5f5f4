"""bench/harnesses/variants.py: QD score at k real evaluations (not executions), paired by seed."""

from __future__ import annotations

import pytest

from tests.helpers import bench_module


def variants_module():  # type: ignore[no-untyped-def]
    return bench_module("variants")


def test_qd_at_counts_evaluations_not_executions() -> None:
    variants = variants_module()
    # The 3rd execution was preempted: still 2 evaluations, the archive unchanged.
    history = [(1, 1.0), (2, 3.0), (2, 3.0), (3, 6.0), (4, 6.5)]
    assert variants.qd_at(history, 2) == 3.0
    assert variants.qd_at(history, 3) == 6.0  # the 4th execution, not the 3rd
    assert variants.qd_at(history, 4) == 6.5
    assert variants.qd_at(history, 5) is None  # the run did fewer
    assert variants.qd_at([], 1) is None


def test_paired_ratios_pair_seeds_that_got_that_far() -> None:
    variants = variants_module()
    mine = {0: [(1, 2.0), (2, 4.0)], 1: [(1, 1.0), (2, 3.0)], 2: [(1, 5.0)]}
    theirs = {0: [(1, 1.0), (2, 2.0)], 1: [(1, 2.0), (2, 6.0)], 2: [(1, 1.0), (2, 1.0)]}
    assert variants.paired_ratios(mine, theirs, 2) == [2.0, 0.5]  # seed 2: mine stopped at 1
    assert variants.paired_ratios(mine, theirs, 1) == [2.0, 0.5, 5.0]
    assert variants.paired_ratios(mine, {0: [(1, 0.0)]}, 1) == []  # no ratio to a zero


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seeds", "0"], "--seeds 0: must be >= 1"),
        (["--at", "50", "0"], "--at 0: must be >= 1"),
        (["--first-seed", "-1"], "--first-seed -1: must be >= 0"),
    ],
)
def test_bad_arguments_are_refused_in_one_line(argv, message, capsys) -> None:  # type: ignore[no-untyped-def]
    variants = variants_module()
    with pytest.raises(SystemExit) as exit_info:
        variants.main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_runs_pair_by_seed_against_the_other_variants(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    variants = variants_module()
    out = tmp_path / "runs"
    argv = ["--variants", "random-recovery", "random", "--evaluations", "4", "--seeds", "2",
            "--first-seed", "5", "--at", "2", "4", "9", "--out", str(out)]  # fmt: skip
    assert variants.main(argv) == 0
    printed = capsys.readouterr().out
    assert "random-recovery seed 5:" in printed
    assert "random          seed 6:" in printed
    assert "4/4 runs done" in printed
    # Each run is the CLI's, recorded: the tables are its metrics.csv.
    history, _ = variants.read_history(out / "random-recovery-s5" / "metrics.csv")
    assert history[-1][0] == 4
    assert (out / "random-s6" / "run.mcap").exists()
    # k beyond the budget is left out; k = 2 and 4 are medians over both seeds.
    assert "| variant | k = 2 | k = 4 |" in printed
    rows = [line for line in printed.splitlines() if line.startswith("| random-recovery | ")]
    assert len(rows) == 2  # the medians, then the QD score at k
    assert "(2) | " in rows[1]
    # Without rfqd in the call there is no ratio table.
    assert "rfqd's QD score at k" not in printed
    # The same folder again: refused before anything runs, nothing recorded is touched.
    with pytest.raises(SystemExit):
        variants.main(argv)
    assert "random-recovery-s5 exists already" in capsys.readouterr().err


def test_a_failed_run_is_a_line_and_the_exit_status(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    variants = variants_module()
    argv = ["--variants", "random", "--evaluations", "2", "--seeds", "1",
            "--set", "qd.initial_random=0", "--out", str(tmp_path / "runs")]  # fmt: skip
    assert variants.main(argv) == 1
    err = capsys.readouterr().err
    assert "variants.py: error: random seed 0: exit 2:" in err
    assert "initial_random" in err


def _row(variant: str, seed: int, history: list[tuple[int, float]]) -> dict:
    return {"variant": variant, "seed": seed, "evaluations": history[-1][0], "left_at": None,
            "size": 1, "coverage": 0.1, "max_fitness": -1.0, "qd_score": history[-1][1],
            "qd_per_eval": 0.0, "qd_history": history}  # fmt: skip


def test_the_ratio_table_pairs_rfqd_with_each_variant_by_seed(capsys) -> None:  # type: ignore[no-untyped-def]
    variants = variants_module()
    rows = [
        _row("rfqd", 0, [(1, 2.0), (2, 8.0)]),
        _row("rfqd", 1, [(1, 1.0), (1, 1.0), (2, 3.0)]),  # a preempted execution
        _row("random-recovery", 0, [(1, 1.0), (2, 4.0)]),
        _row("random-recovery", 1, [(1, 2.0), (2, 2.0)]),
    ]
    variants.print_tables(rows, ["rfqd", "random-recovery", "no-da"], 2, [1, 2])
    out = capsys.readouterr().out
    assert "| no-da | - | - | - | - | - | - | - |" in out  # every run of it failed
    # k = 1: 2/1 and 1/2; k = 2: 8/4 and 3/2.
    assert "| random-recovery | 1.25x (0.50-2.00), 1/2 | 1.75x (1.50-2.00), 2/2 |" in out
