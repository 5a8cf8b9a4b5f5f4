"""bench/harnesses/paper.py: cells as processes, resume, the table and figures (tiny budgets)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tests.helpers import ROOT, bench_module


def paper_module():  # type: ignore[no-untyped-def]
    return bench_module("paper")


def refusing(launched: list[list[str]]):  # type: ignore[no-untyped-def]
    """A stand-in for ``paper._stream`` that records each command and fails it."""

    def refuse(argv, log, on_line, stopping):  # type: ignore[no-untyped-def]
        launched.append(argv)
        return 2, ["not this time"]

    return refuse


def paper_refusing(monkeypatch):  # type: ignore[no-untyped-def]
    """The bench module with its cells refused (:func:`refusing`), and the commands list."""
    paper = paper_module()
    launched: list[list[str]] = []
    monkeypatch.setattr(paper, "_stream", refusing(launched))
    return paper, launched


@pytest.mark.slow
def test_cells_run_resume_and_fill_the_table(tmp_path: Path, capsys) -> None:
    paper = paper_module()
    out = tmp_path / "paper"
    argv = [
        "--out", str(out), "--seeds", "1", "--variants", "random", "map-elites",
        "--trials", "1", "--mazes", str(ROOT / "rfqd_rt" / "mazes" / "default.toml"),
        "--damage", "0", "--navigation-set", "navigation.max_actions=2", "--progress-s", "0",
    ]  # fmt: skip
    assert paper.main([*argv, "--hours", "0.004"]) == 0
    state = json.loads((out / "cells.json").read_text())
    assert set(state) == {"random-s0", "map-elites-s0"}
    for cell in state.values():
        assert cell["run"]["stop_reason"] == "time budget reached"
        assert cell["navigation"]["default"]["trials"] == 1
        assert cell["navigation"]["default"]["actions"] == [2]
    first = paper.cell_figures(out / "runs" / "random-s0")
    assert 0 < first["run_time_s"] <= 0.004 * 3600 + 6  # the budget, and the execution at its end
    assert 0.5 < first["duty_cycle"] <= 1.0
    assert first["recovering"] == 0.0  # random controllers never recover

    # A matched cell runs as many evaluations as its reference cell of the same seed.
    paper.MATCHED = {"random-recovery": "random"}
    launched: list[list[str]] = []

    real_stream, paper._stream = paper._stream, refusing(launched)
    try:
        assert paper.main([*argv, "--hours", "0.004", "--variants", "random-recovery"]) == 1
        (run_argv,) = launched
        at = run_argv.index("--evaluations")
        assert first["evaluations"] > 0
        assert run_argv[at + 1] == str(first["evaluations"])
        assert run_argv[run_argv.index("--variant") + 1] == "random-recovery"
        # A reference that never ran (a new folder's cell: this one matched random's).
        paper.MATCHED = {"random-recovery": "no-da"}
        state = json.loads((out / "cells.json").read_text())
        del state["random-recovery-s0"]
        (out / "cells.json").write_text(json.dumps(state))
        capsys.readouterr()
        paper.main([*argv, "--hours", "0.004", "--variants", "random-recovery"])
        assert "as many evaluations as no-da-s0, which has not finished" in capsys.readouterr().out
        assert len(launched) == 1
    finally:
        paper._stream = real_stream
    state = json.loads((out / "cells.json").read_text())
    state.pop("random-recovery-s0", None)
    (out / "cells.json").write_text(json.dumps(state))

    # Run again: nothing is redone, but a navigation case that ended in an error (e.g. the
    # checkpoint refused) is tried again, and named under the table until it is done.
    state["map-elites-s0"]["navigation"]["default"] = {"error": "rfqd-rt: error: refused"}
    (out / "cells.json").write_text(json.dumps(state))
    assert "map-elites-s0 default: rfqd-rt: error: refused" in paper.table(
        [paper.Cell("map-elites", 0)], paper.parse_args(argv), paper.State(out / "cells.json")
    )
    capsys.readouterr()
    assert paper.main([*argv, "--hours", "0.004"]) == 0
    assert "2 cells, 1 done already" in capsys.readouterr().out
    state = json.loads((out / "cells.json").read_text())
    assert state["map-elites-s0"]["navigation"]["default"]["trials"] == 1
    capsys.readouterr()
    assert paper.main([*argv, "--hours", "0.004"]) == 0
    assert "2 cells, 2 done already" in capsys.readouterr().out

    # A cell cut short (its run not marked done) continues from its checkpoint. At another
    # --hours it is refused: the finished map-elites cell would stay at the old budget.
    state["random-s0"].pop("run")
    (out / "cells.json").write_text(json.dumps(state))
    assert paper.main([*argv, "--hours", "0.008"]) == 2
    assert "was started with --hours 0.004, this call gives 0.008" in capsys.readouterr().err
    assert paper.main([*argv, "--hours", "0.004"]) == 0
    printed = capsys.readouterr().out
    assert "random-s0: continuing from its checkpoint" in printed
    assert "map-elites-s0: starting" not in printed
    resumed = paper.cell_figures(out / "runs" / "random-s0")
    assert resumed["executions"] == first["executions"]  # at its budget already: nothing lost

    # The table: a row per variant with its numbers, the navigation row, the figures.
    table = (out / "paper.md").read_text()
    rows = {line.split("|")[1].strip(): line for line in table.splitlines() if line.count("|") > 3}
    assert "time budget reached" in rows["random"]
    header = rows["variant"].split("|")
    assert header[7].strip() == "tip preemptions"
    assert header[9].strip() == "time recovering"
    assert rows["random"].split("|")[9].strip() == "0.0 %"
    assert "0/1, 2 actions" in table
    assert (out / "progress.png").stat().st_size > 0
    assert (out / "navigation.png").stat().st_size > 0
    assert (out / "runs" / "random-s0" / "report" / "archive.png").exists()


def test_a_cell_stopped_by_a_request_or_a_signal_is_continued_not_counted_done() -> None:
    paper = paper_module()
    for reason in ("stop requested", "stopped by the operator", "SIGINT received",
                   "SIGTERM received"):  # fmt: skip
        assert paper.interrupted(reason), reason
    for reason in ("time budget reached", "evaluation budget reached", "fell: tilt 1.2 rad"):
        assert not paper.interrupted(reason), reason


# A stand-in for the CLI: a "run" that counts the SIGINTs it gets and stops at the first
# as a daemon does ("SIGINT received", exit 0), so the table's Ctrl-C can be tested for real.
FAKE_CLI = """
import signal, sys
from pathlib import Path
marks = Path(sys.argv[1])
seed = sys.argv[sys.argv.index("--seed") + 1]
def stop(signum, frame):
    with (marks / f"sigint-{seed}").open("a") as f:
        f.write("1")
    print("stopped after 3 evaluations: SIGINT received (resume it)", flush=True)
    sys.exit(0)
signal.signal(signal.SIGINT, stop)
(marks / f"started-{seed}").write_text("")
while True:
    signal.pause()
"""


def test_a_stop_of_the_table_stops_its_cell_once_and_starts_no_other(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import signal
    import sys
    import threading

    paper = paper_module()
    script = tmp_path / "fake_cli.py"
    script.write_text(FAKE_CLI)
    monkeypatch.setattr(paper, "CLI", [sys.executable, str(script), str(tmp_path)])
    out = tmp_path / "paper"

    def ctrl_c_once_started() -> None:
        started = tmp_path / "started-0"
        for _ in range(6000):  # waits for the event (the cell's start), not for a duration
            if started.exists():
                os.kill(os.getpid(), signal.SIGINT)
                return
            threading.Event().wait(0.01)

    before = signal.getsignal(signal.SIGINT)
    stopper = threading.Thread(target=ctrl_c_once_started)
    stopper.start()
    code = paper.main(["--out", str(out), "--seeds", "2", "--variants", "random",
                       "--mazes", "--damage", "0", "--jobs", "1"])  # fmt: skip
    stopper.join()
    printed = capsys.readouterr().out
    assert code == 130
    assert (tmp_path / "sigint-0").read_text() == "1"  # the cell got one SIGINT, forwarded
    assert not (tmp_path / "started-1").exists()  # the next cell never started
    assert "random-s0: interrupted (SIGINT received)" in printed
    assert "random-s1: not started: the table was stopped" in printed
    assert "stopped: 2 of 2 cells not finished; run the same command again" in printed
    state = json.loads((out / "cells.json").read_text())
    assert "run" not in state.get("random-s0", {})  # continued next time, not counted done
    assert signal.getsignal(signal.SIGINT) is before  # the caller's handler is back


def test_bad_arguments_are_one_line_errors(capsys) -> None:
    paper = paper_module()
    with pytest.raises(SystemExit):
        paper.parse_args(["--seeds", "0"])
    assert "--seeds 0: must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        paper.parse_args(["--damage", "7"])
    assert "--damage 7: must be a leg 1-4" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        paper.parse_args(["--set", "model.no_such_key=1"])
    assert "--set:" in capsys.readouterr().err


def test_only_seeds_runs_those_cells_and_refuses_a_seed_outside_the_table(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    paper, launched = paper_refusing(monkeypatch)
    argv = ["--out", str(tmp_path / "paper"), "--seeds", "4", "--variants", "random",
            "--mazes", "--damage", "0", "--only-seeds", "3", "1"]  # fmt: skip
    assert paper.main(argv) == 1  # the stand-in fails the cells it is given
    seeds = sorted(run_argv[run_argv.index("--seed") + 1] for run_argv in launched)
    assert seeds == ["1", "3"]
    assert "2 cells, 0 done already" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        paper.parse_args(["--seeds", "4", "--only-seeds", "1", "4"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--only-seeds 4: the table's seeds are 0-3 (--seeds 4)" in err
    with pytest.raises(SystemExit):
        paper.parse_args(["--seeds", "1", "--only-seeds", "1"])
    assert "--only-seeds 1: the table's seeds are 0 (--seeds 1)" in capsys.readouterr().err


def test_navigation_bars_are_over_the_cells_that_navigated() -> None:
    paper = paper_module()

    class Done:  # a table half done: seed 1 has run, seed 0 has not navigated yet
        def get(self, name: str) -> dict:
            trials = {"rfqd-concurrent-s1": {"maze": {"successes": 5, "trials": 5}},
                      "rfqd-concurrent-s2": {"maze": {"successes": 2, "trials": 5},
                                             "other": {"error": "crashed"}}}  # fmt: skip
            return {"navigation": trials[name]} if name in trials else {}

    cells = [paper.Cell("rfqd-concurrent", s) for s in range(4)]
    assert paper.navigation_success(cells, Done()) == {"rfqd-concurrent": {"maze": 0.7}}


def test_the_damaged_leg_is_navigated_once_per_kind_by_rfqd_only() -> None:
    paper = paper_module()
    args = paper.parse_args(["--mazes", "--damage", "2"])
    cases = dict(paper.navigation_cases(paper.Cell("rfqd-concurrent", 0), args))
    # The limp case keeps its name of tables from before kinds: resumed, not redone.
    assert list(cases) == ["damaged leg 2", "damaged leg 2 (locked)"]
    assert cases["damaged leg 2 (locked)"][:4] == ["--damage", "2", "--damage-kind", "locked"]
    assert paper.navigation_cases(paper.Cell("no-da", 0), args) == []
    only = paper.parse_args(["--mazes", "--damage-kinds", "locked"])
    assert [c for c, _ in paper.navigation_cases(paper.Cell("rfqd-sequential", 1), only)] == [
        "damaged leg 1 (locked)"
    ]
    with pytest.raises(SystemExit):
        paper.parse_args(["--damage-kinds", "bent"])


def test_set_reaches_every_cell_and_a_table_keeps_one(tmp_path: Path, capsys) -> None:
    paper = paper_module()
    out = tmp_path / "paper"
    launched: list[list[str]] = []

    real_stream, paper._stream = paper._stream, refusing(launched)
    argv = ["--out", str(out), "--seeds", "2", "--variants", "random", "--mazes", "--damage", "0"]
    try:
        assert paper.main([*argv, "--set", "model.mirror_augment=true"]) == 1
        assert len(launched) == 2
        for run_argv in launched:
            sets = [run_argv[i + 1] for i, flag in enumerate(run_argv) if flag == "--set"]
            assert "model.mirror_augment=true" in sets
        state = json.loads((out / "cells.json").read_text())
        assert state["random-s0"]["set"] == ["model.mirror_augment=true"]
        capsys.readouterr()
        # The same table without the override (or with another) is refused, nothing launched.
        assert paper.main(argv) == 2
        err = capsys.readouterr().err
        for named in ("random-s0", "model.mirror_augment=true", "--out"):
            assert named in err
        assert len(err.strip().splitlines()) == 1
        assert len(launched) == 2
        assert paper.main([*argv, "--set", "model.mirror_augment=true", "--table-only"]) == 1
        assert "model.mirror_augment=true" in (out / "paper.md").read_text().splitlines()[0]
    finally:
        paper._stream = real_stream


def figures_of(paper, **changes: object) -> dict:  # type: ignore[no-untyped-def]
    """What ``cell_figures`` reads from a run folder, for a small finished cell, with
    ``changes``."""
    figures = {
        "executions": 10, "evaluations": 10, "run_time_s": 60.0, "duty_cycle": 1.0,
        "recovering": 0.0, "qd_at": {str(k): None for k in paper.QD_AT}, "final_qd_score": 0.0,
        "final_coverage": 0.1, "falls": 0, "zone_exits": 0, "tip_preemptions": 0, "picks": None,
    }  # fmt: skip
    unknown = set(changes) - set(figures)
    assert not unknown, f"not a cell figure: {unknown}"
    return {**figures, **changes}


def test_the_table_gives_the_models_picks_per_variant(tmp_path: Path, monkeypatch) -> None:
    paper = paper_module()
    cells = [paper.Cell("rfqd-concurrent", 0), paper.Cell("rfqd-concurrent", 1),
             paper.Cell("no-da", 0)]  # fmt: skip
    state = paper.State(tmp_path / "cells.json")
    for cell in cells:
        state.update(cell.name, run={"stop_reason": "time budget reached"})
    base = figures_of(paper)
    picks = {
        "rfqd-concurrent-s0": {"picks": 900, "median_error_m": 0.10,
                               "error_per_disagreement": 3.0, "error_per_predictive_spread": 1.8,
                               "error_per_expected_error": 0.98},
        # recorded before the predictive spread was published: no ratio to it
        "rfqd-concurrent-s1": {"picks": 1100, "median_error_m": 0.08,
                               "error_per_disagreement": 2.5,
                               "error_per_predictive_spread": float("nan"),
                               "error_per_expected_error": 1.02},
    }  # fmt: skip
    monkeypatch.setattr(
        paper, "cell_figures", lambda run_dir: {**base, "picks": picks.get(run_dir.name)}
    )
    args = paper.parse_args(["--out", str(tmp_path), "--seeds", "2"])
    table = paper.table(cells, args, state)
    rows = [line for line in table.splitlines() if "error / expected error [0.5-2]" in line]
    assert len(rows) == 1  # the picks' table, once
    picked = [line for line in table.splitlines() if line.startswith("| rfqd-concurrent | 1000")]
    assert picked == ["| rfqd-concurrent | 1000 (900-1100) | 9.0 (8.0-10.0) cm | "
                      "2.75 (2.50-3.00) | 1.80 | 1.00 (0.98-1.02) |"]  # fmt: skip
    # no-da has no model: no row of picks.
    assert not any(line.startswith("| no-da |") and " cm |" in line for line in table.splitlines())


def test_navigation_results_count_falls_with_or_without_the_column(tmp_path: Path) -> None:
    paper = paper_module()
    new = tmp_path / "new.csv"
    new.write_text("trial,success,actions,time_s,collisions,fell,distance_to_goal_m,stop_reason\n"
                   "0,1,12,60.0,3,0,0.040,goal\n"
                   "1,0,35,170.2,30,1,0.900,fell: tilt 1.20 rad > 1.0 rad\n")  # fmt: skip
    assert paper.read_navigation(new) == {"trials": 2, "successes": 1, "actions": [12, 35],
                                          "falls": 1}  # fmt: skip
    old = tmp_path / "old.csv"  # written before trials could end in a fall
    old.write_text("trial,success,actions,time_s,collisions,distance_to_goal_m,stop_reason\n"
                   "0,1,12,60.0,3,0.040,goal\n")  # fmt: skip
    assert paper.read_navigation(old)["falls"] == 0


def table_of(paper, cells, figures: dict, stop_reason: str, tmp_path: Path, monkeypatch) -> str:  # type: ignore[no-untyped-def]
    """The table of ``cells``, each run and ended by ``stop_reason``, every one with
    ``figures`` (what ``cell_figures`` would have read from its run folder)."""
    state = paper.State(tmp_path / "cells.json")
    for cell in cells:
        state.update(cell.name, run={"stop_reason": stop_reason})
    monkeypatch.setattr(paper, "cell_figures", lambda run_dir: figures)
    seeds = str(1 + max(c.seed for c in cells))
    return paper.table(cells, paper.parse_args(["--out", str(tmp_path), "--seeds", seeds]), state)


def test_the_table_puts_the_papers_duty_cycle_beside_sequential_rfqds(
    tmp_path: Path, monkeypatch
) -> None:
    paper = paper_module()
    cells = [paper.Cell("rfqd-sequential", 0), paper.Cell("no-da", 0)]
    figures = figures_of(
        paper, executions=526, evaluations=484, run_time_s=7200.0, duty_cycle=0.344,
        recovering=0.006, final_qd_score=443.0, final_coverage=0.36, tip_preemptions=37,
    )  # fmt: skip
    table = table_of(paper, cells, figures, "time budget reached", tmp_path, monkeypatch)
    (sequential,) = [line for line in table.splitlines() if line.startswith("| rfqd-sequential")]
    assert "| 37 | 0.34 [0.42] | 0.6 % |" in sequential
    # falls and zone exits per hour of robot time (2 h here), the paper's 0 exits beside
    assert "| 0 (0.00/h) | 0 (0.00/h) [0] | 37 |" in sequential
    (no_da,) = [line for line in table.splitlines() if line.startswith("| no-da")]
    assert "| 0.34 | " in no_da  # the paper gives no duty cycle for no-DA


def test_a_second_call_on_a_folder_in_use_is_refused_and_runs_nothing(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    paper, launched = paper_refusing(monkeypatch)
    out = tmp_path / "paper"
    out.mkdir()
    argv = ["--out", str(out), "--seeds", "1", "--variants", "random", "--mazes", "--damage", "0"]
    with paper.table_lock(out) as holder:  # another paper.py running on the folder
        assert holder is None
        assert paper.main([*argv, "--only-seeds", "0"]) == 2
        err = capsys.readouterr().err.strip()
        assert err == (
            f"paper.py: error: {out} is in use by another paper.py (pid {os.getpid()}): one call "
            "per folder; run more cells at once with --jobs, or give another --out"
        )
        assert launched == []
        assert not (out / "cells.json").exists()
        assert paper.main([*argv, "--table-only"]) == 0  # reading the table is not running
    assert paper.main(argv) == 1  # free again: it runs (the stand-in fails the cell)
    assert len(launched) == 1


# A table's cells share one calibration and one duration: another --hours would extend a
# cut cell and leave a finished one as it was.
@pytest.mark.parametrize(
    ("flag", "key", "given", "default", "in_argv"),
    [
        ("--compute-scale", "compute_scale", 2.95, 2.0, "learner.compute_scale=2.95"),
        ("--hours", "hours", 0.5, 2.0, "0.5h"),
    ],
)
def test_a_table_keeps_one_compute_scale_and_duration(
    tmp_path: Path, capsys, monkeypatch, flag: str, key: str, given: float, default: float,
    in_argv: str,
) -> None:  # fmt: skip
    paper, launched = paper_refusing(monkeypatch)
    out = tmp_path / "paper"
    argv = ["--out", str(out), "--seeds", "3", "--variants", "random", "--mazes", "--damage", "0"]
    assert paper.main([*argv, "--only-seeds", "0", flag, str(given)]) == 1
    assert in_argv in launched[0]
    assert json.loads((out / "cells.json").read_text())["random-s0"][key] == given
    capsys.readouterr()
    # Seed 1 at the default would make a table of two: refused, nothing launched.
    assert paper.main([*argv, "--only-seeds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"paper.py: error: random-s0 in {out / 'cells.json'} was started with {flag} {given}, "
        f"this call gives {default}: give the same, or another --out"
    )
    assert len(launched) == 1
    assert paper.main([*argv, "--only-seeds", "1", flag, str(given)]) == 1
    assert len(launched) == 2
    # A cell recorded before the key was (no entry for it) is not checked.
    state = json.loads((out / "cells.json").read_text())
    for cell in state.values():
        del cell[key]
    (out / "cells.json").write_text(json.dumps(state))
    assert paper.main([*argv, "--only-seeds", "2"]) == 1
    assert len(launched) == 3


@pytest.mark.parametrize("text", ['{"random-s0": {"run": ', "[1, 2]", "\xff\xfe"])
def test_a_state_that_is_not_a_tables_is_a_one_line_error(
    tmp_path: Path, capsys, text: str
) -> None:
    paper = paper_module()
    out = tmp_path / "paper"
    out.mkdir()
    (out / "cells.json").write_bytes(text.encode("latin-1"))
    argv = ["--out", str(out), "--variants", "random", "--mazes", "--damage", "0"]
    assert paper.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"paper.py: error: {out / 'cells.json'} is not a table's state (")
    assert (out / "cells.json").read_bytes() == text.encode("latin-1")  # left as it was


def test_falls_and_zone_exits_are_per_hour_of_the_variants_robot_time(
    tmp_path: Path, monkeypatch
) -> None:
    paper = paper_module()
    cells = [paper.Cell("map-elites", 0), paper.Cell("map-elites", 1)]
    left_early = figures_of(  # each cell left the zone after 6 minutes: 0.2 robot-hours
        paper, executions=70, evaluations=60, run_time_s=360.0, duty_cycle=0.97,
        final_qd_score=40.0, final_coverage=0.02, zone_exits=1,
    )  # fmt: skip
    table = table_of(paper, cells, left_early, "left the recovery zone", tmp_path, monkeypatch)
    (row,) = [line for line in table.splitlines() if line.startswith("| map-elites")]
    assert "| 2x left the recovery zone | 0 (0.00/h) | 2 (10.00/h) | 0 (0-0) |" in row


def test_progress_gives_each_cells_simulated_time_and_the_wall_time_left(tmp_path: Path) -> None:
    # The truncated execution line showed a descriptor, not how far a 2-hour cell was.
    paper = paper_module()
    run = tmp_path / "runs" / "rfqd-sequential-s2"
    run.mkdir(parents=True)
    header = "episode,evaluations,end_s,run_time_s,qd_score\n"
    (run / "metrics.csv").write_text(header + "0,1,6.0,6.0,1.3\n1,2,1800.0,1800.0,20.5\n")
    line = (
        "eval  139  explore bsp   descriptor (-0.217, +0.179) m  fitness -0.124  replaced  |  "
        "evals 132  archive 80  coverage 18.2%  QD score 184.3  max fitness -0.004  model v13"
    )
    progress = paper.Progress(0.0, 2, tmp_path / "runs", budget_s=7200.0)
    first = progress.summary("rfqd-sequential-s2", line, now_wall_s=1000.0)
    assert first == "0.50 h of 2 h simulated (25 %), 132 evaluations, QD score 184.3"
    with (run / "metrics.csv").open("a") as f:
        f.write("2,3,2400.0,2400.0,21.0\n")  # 600 simulated seconds in 300 wall seconds
    later = progress.summary("rfqd-sequential-s2", line, now_wall_s=1300.0)
    assert later == (
        "0.67 h of 2 h simulated (33 %), 132 evaluations, QD score 184.3; "
        "2.00x real time, about 40 min to its 2 h"
    )
    with (run / "metrics.csv").open("a") as f:
        f.write("3,4,24")  # a row being written: the execution line meanwhile
    assert progress.summary("rfqd-sequential-s2", line, 1400.0) == line[:110]
    assert progress.summary("no-da-s0", line, 1400.0) == line[:110]  # no run folder yet
    assert paper.last_run_time_s(tmp_path / "nowhere") is None


def test_random_matches_picks_the_cell_chance_runs_as_many_evaluations_as(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    paper, launched = paper_refusing(monkeypatch)
    # A folder where seed 0's concurrent cell has run (of 37 evaluations).
    out = tmp_path / "paper"
    finished = {"run": {"stop_reason": "time budget reached", "wall_s": 1.0}}
    out.mkdir()
    (out / "cells.json").write_text(json.dumps({"rfqd-concurrent-s0": finished}))
    figures = {"rfqd-concurrent-s0": 37}
    monkeypatch.setattr(paper, "cell_figures", lambda run: {"evaluations": figures[run.name]})
    argv = ["--out", str(out), "--seeds", "1", "--variants", "random-recovery", "--mazes",
            "--damage", "0"]  # fmt: skip
    assert paper.main([*argv, "--random-matches", "rfqd-concurrent"]) == 1  # refused stream
    (run_argv,) = launched
    assert run_argv[run_argv.index("--evaluations") + 1] == "37"
    state = json.loads((out / "cells.json").read_text())
    assert state["random-recovery-s0"]["matches"] == "rfqd-concurrent"
    assert "as many real evaluations as rfqd-concurrent's" in capsys.readouterr().out
    # The same folder at the default match (rfqd-sequential) would mix two baselines.
    assert paper.main(argv) == 2
    err = capsys.readouterr().err
    assert "runs as many evaluations as rfqd-concurrent's cell" in err
    assert "this call matches rfqd-sequential's: give --random-matches rfqd-concurrent" in err
    assert len(launched) == 1
    with pytest.raises(SystemExit):
        paper.parse_args(["--random-matches", "random-recovery"])
