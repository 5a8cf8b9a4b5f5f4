"""rfqd-rt experiment: files validated before any cell starts, the local default's cells,
resuming a grid, and the results of a half-done folder."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import pytest

from scheduler.cli import main
from scheduler.experiment.results import update_readme_headline
from scheduler.experiment.spec import ExperimentError, parse_experiment
from tests.helpers import DATA, ROOT

SMOKE = ROOT / "experiments" / "smoke.toml"


GOOD = "name = 'bad'\nseeds = [0]\n[variants.no-da]\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[variants.rfqd-fast]\nset = ['run.schedule=sequential']\n",
            "unknown variant 'rfqd-fast'",
        ),
        ("[variants.no-da]\nset = ['model.hiden_units=3']\n", "unknown key 'model.hiden_units'"),
        ("seeds = [0, -1]\n[variants.no-da]\n", "seeds = -1: must be an integer >= 0"),
        ("seeds = [0, 0]\n[variants.no-da]\n", "a seed is given twice"),
        ("hours = inf\n[variants.no-da]\n", "hours = inf: must be a finite number > 0"),
        ("colour = 1\n" + GOOD, "unknown key 'colour' in the top level"),
        (GOOD + "[navigation]\nmazes = ['maze-of-doom']\n", "'maze-of-doom': no such maze"),
        (GOOD + "[variants.random-recovery]\nmatches = 'rfqd'\n", "matches = 'rfqd'"),
        ("[variants.no-da\n", "not valid TOML"),
    ],
)
def test_a_bad_experiment_file_is_one_line_before_any_cell_starts(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    assert main(["experiment", "run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert message in err
    assert "Traceback" not in err
    assert not out.exists()  # nothing started


def test_seeds_outside_the_file_are_refused(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["experiment", "run", str(SMOKE), "--out", str(tmp_path / "o"),
                 "--only-seeds", "7"]) == 2  # fmt: skip
    assert "--only-seeds 7: the experiment's seeds are 0, 1" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_variants_take_their_name_as_the_algorithm_and_matched_ones_come_last() -> None:
    spec = parse_experiment(
        "seeds = [3, 1]\n[variants.random-recovery]\nmatches = 'rfqd-sequential'\n"
        "[variants.rfqd-sequential]\nset = ['run.variant=rfqd', 'run.schedule=sequential']\n"
    )
    assert spec.variant("random-recovery").overrides == ("run.variant=random-recovery",)
    assert [c.name for c in spec.cells()] == [
        "rfqd-sequential-s3", "rfqd-sequential-s1", "random-recovery-s3", "random-recovery-s1"
    ]  # fmt: skip
    assert spec.config("rfqd-sequential", seed=1).run.schedule == "sequential"
    with pytest.raises(ExperimentError, match=r"\[variants.a\] matches b, which matches too"):
        parse_experiment("[variants.a]\nset=['run.variant=rfqd']\nmatches='b'\n"
                         "[variants.b]\nset=['run.variant=rfqd']\nmatches='rfqd'\n"
                         "[variants.rfqd]\n")  # fmt: skip


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_the_local_default_runs_resumes_and_tabulates_a_half_done_grid(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "smoke"
    argv = ["experiment", "run", str(SMOKE), "--out", str(out), "--only-seeds", "1",
            "--workers", "1"]  # fmt: skip
    assert main(argv) == 0
    for cell in ("no-da-s1", "random-recovery-s1"):  # as on a cluster: tests/data/smoke/
        expected = (DATA / "smoke" / f"{cell}.csv").read_bytes()
        assert (out / "cells" / cell / "metrics.csv").read_bytes() == expected
    capsys.readouterr()
    record = out / "records" / "no-da-s1.json"
    before = record.stat().st_mtime_ns
    assert main(argv) == 0  # the same command again: nothing to do
    assert "2 done already" in capsys.readouterr().out
    assert record.stat().st_mtime_ns == before
    docs = tmp_path / "docs"
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- headline: old.md -->\n| a |\n<!-- headline: end -->\n")
    table = ["experiment", "table", str(out), "--docs", str(docs), "--readme", str(readme),
             "--no-figures"]  # fmt: skip
    assert main(table) == 0
    text = capsys.readouterr().out
    assert "Not done (yet): no-da-s0, random-recovery-s0" in text
    rows = _rows(out / "results.csv")
    assert {(r["variant"], r["seed"], r["k"]) for r in rows} == {
        ("no-da", "1", "10"), ("random-recovery", "1", "10")
    }  # fmt: skip
    metrics = _rows(out / "cells" / "no-da-s1" / "metrics.csv")
    tenth = next(m for m in metrics if int(m["evaluations"]) >= 10)
    no_da = next(r for r in rows if r["variant"] == "no-da")
    assert float(no_da["qd_score"]) == pytest.approx(float(tenth["qd_score"]))
    assert int(no_da["evaluations"]) == 10
    trials = _rows(out / "trials.csv")
    assert {(t["variant"], t["seed"], t["case"]) for t in trials} == {
        ("no-da", "1", "default"), ("random-recovery", "1", "default")
    }  # fmt: skip
    (record_file,) = docs.glob("*-smoke.md")
    body = record_file.read_text()
    for field in ("| commit |", "| host |", "| experiment file | digest", "## Headline"):
        assert field in body
    assert "| random-recovery | 1 | 10 |" in readme.read_text()
    assert f"<!-- headline: {docs.name}/{record_file.name} -->" in readme.read_text()


def test_the_readme_headline_needs_its_block(tmp_path: Path) -> None:
    readme, record = tmp_path / "README.md", tmp_path / "r.md"
    readme.write_text("# no block\n")
    record.write_text("## Headline\n\n| a |\n|---|\n")
    with pytest.raises(ExperimentError, match="no '<!-- headline: FILE -->' block"):
        update_readme_headline(readme, record)


def test_a_worker_that_does_not_share_the_folder_refuses_the_cell(tmp_path: Path) -> None:
    from scheduler.experiment.cell import CellError, CellTask, run_cell

    shutil.rmtree(tmp_path)  # the experiment's folder is not there on this "worker"
    task = CellTask(out=str(tmp_path), experiment_id="abc", name="no-da-s0", start_args=(),
                    budget_args=())  # fmt: skip
    with pytest.raises(CellError, match="every worker must share the output folder"):
        run_cell(task)


def test_a_run_stopped_by_a_request_or_a_signal_is_continued_not_counted_done() -> None:
    from scheduler.experiment.cell import interrupted

    for reason in ("stop requested", "stopped by the operator", "SIGINT received",
                   "SIGTERM received", None):  # fmt: skip
        assert interrupted(reason)
    for reason in ("time budget reached", "evaluation budget reached", "the robot fell"):
        assert not interrupted(reason)


def test_ratios_pair_the_seeds_that_both_reached_k() -> None:
    import numpy as np

    from scheduler.experiment.results import CellResult, paired_ratios

    def cell(seed: int, qd: list[float]) -> CellResult:
        curve = {"evaluations": np.arange(1, len(qd) + 1, dtype=float),
                 "qd_score": np.array(qd, dtype=float)}  # fmt: skip
        curve |= {k: np.zeros(len(qd)) for k in ("coverage", "max_fitness", "run_time_s")}
        return CellResult("v", seed, {}, {}, curve)

    mine = [cell(0, [1, 4]), cell(1, [2, 6]), cell(2, [3])]
    theirs = [cell(0, [1, 2]), cell(1, [1, 3]), cell(3, [9, 9])]
    assert paired_ratios(mine, theirs, 2) == [2.0, 2.0]  # seed 2 never reached k, seed 3 unpaired
    assert paired_ratios(mine, theirs, 1) == [1.0, 2.0]
