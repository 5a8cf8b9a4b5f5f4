"""replay.run_data, replay.report and ``rfqd-rt report``: every figure from a short run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from replay.report import REPORT_FILES, summary_text, write_comparison, write_report
from replay.run_data import load_run
from replay.run_directory import RunDirectory
from scheduler.cli import main
from scheduler.resume import plan_resume
from scheduler.simulated_run import run_simulated_session
from tests.helpers import small_rfqd_config

# Zones of the default size, so that the short run explores, recovers and gets preempted.
ZONED = (
    "zones.exploration_radius_m=0.25", "zones.beta_m=0.1", "zones.recovery_radius_m=1.0",
    "run.evaluations=8",
)  # fmt: skip


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[Path, Path]:
    """A run of two segments (resumed once) and a plain MAP-Elites run."""
    root = tmp_path_factory.mktemp("runs")
    first = RunDirectory.at(root / "rfqd")
    run_simulated_session(small_rfqd_config(*ZONED, "run.evaluations=5"), run_dir=first)
    plan = plan_resume(first.path, ["run.evaluations=8"])
    run_simulated_session(plan.config, run_dir=plan.directory, resume=plan.checkpoint)
    second = RunDirectory.at(root / "map-elites")
    run_simulated_session(small_rfqd_config(*ZONED, "run.variant=map-elites"), run_dir=second)
    return first.path, second.path


def test_a_run_loads_with_its_archive_trace_and_events(two_runs) -> None:
    run = load_run(two_runs[0])
    assert run.segments == 2
    assert run.archive is not None
    assert len(run.archive) == int(run.metrics["archive_size"][-1])
    assert [e.index for e in run.episodes] == list(range(len(run.episodes)))
    assert len(run.trace.run_time_s) > 100
    assert np.all(np.diff(run.trace.run_time_s) >= 0)  # one clock over both segments
    explore, recover = (run.trace.mode == i for i in (1, 2))
    assert explore.any()
    assert recover.any()
    assert run.model
    assert run.safety


def test_report_writes_every_figure_readably(two_runs, tmp_path: Path) -> None:
    run = load_run(two_runs[0])
    written = write_report(run, tmp_path)
    assert sorted(p.name for p in written) == sorted(REPORT_FILES)
    for path in written:
        if path.suffix == ".png":
            image = imread(path)
            assert image.shape[0] >= 400, path.name
            assert image.shape[1] >= 600, path.name
            assert image[..., :3].std() > 0.05, f"{path.name} is blank"
    summary = (tmp_path / "summary.txt").read_text()
    assert "2 segment(s)" in summary
    assert "final archive" in summary


def test_without_a_checkpoint_the_report_says_why(two_runs, tmp_path: Path) -> None:
    import shutil

    copy = shutil.copytree(two_runs[1], tmp_path / "copy")
    shutil.rmtree(copy / "checkpoint")
    run = load_run(copy)
    assert run.archive is None
    assert "no checkpoint" in summary_text(run)
    assert len(write_report(run, tmp_path / "out")) == len(REPORT_FILES)


def test_compare_overlays_runs(two_runs, tmp_path: Path) -> None:
    runs = [load_run(path) for path in two_runs]
    path = write_comparison(runs, tmp_path / "compare.png")
    assert imread(path).shape[1] >= 1000
    with pytest.raises(ValueError, match="at least 2 runs"):
        write_comparison(runs[:1], tmp_path / "one.png")


def test_the_report_command(two_runs, tmp_path: Path, capsys) -> None:
    assert main(["report", str(two_runs[1])]) == 0
    assert (two_runs[1] / "report" / "archive.png").is_file()
    assert "variant map-elites" in capsys.readouterr().out
    assert main(["report", "--compare", *map(str, two_runs), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "compare.png").is_file()
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "no run directory" in capsys.readouterr().err


def test_replay_of_a_resumed_run_plays_every_segment_in_order(two_runs, capsys) -> None:
    import json

    assert main(["replay", str(two_runs[0]), "--print", "--topics", "episode"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["message"]["index"] for line in lines] == list(range(8))
    times = [line["log_time_s"] for line in lines]
    assert times == sorted(times)


def test_falls_and_zone_exits_are_reported_per_robot_hour(two_runs) -> None:
    from replay.report import safety_rates

    for path in two_runs:
        run = load_run(path)
        rates = safety_rates(run)
        stops = [e.cause for e in run.safety if e.event == "stop"]
        assert rates["falls"] == sum(c.startswith("fall") for c in stops)
        assert rates["zone exits"] == sum(c.startswith("left the recovery zone") for c in stops)
        assert rates["hours"] == pytest.approx(np.nanmax(run.metrics["run_time_s"]) / 3600)
        assert rates["zone exits per hour"] == pytest.approx(rates["zone exits"] / rates["hours"])
        assert "per robot-hour" in summary_text(run)


def test_the_summary_names_an_exploration_zone_exit_apart_from_a_recovery_zone_one(
    two_runs,
) -> None:
    # "safety events: zone_exit 41" beside "recovery-zone exits 0.00" read as a contradiction
    # (a 2-hour cell): a zone_exit event is the exploration zone's, after which recovery runs.
    import dataclasses

    from replay.run_data import SafetyEvent

    run = load_run(two_runs[0])
    run = dataclasses.replace(run, safety=[
        SafetyEvent(run_time_s=1.0, event="zone_exit", cause="left the exploration zone"),
        SafetyEvent(run_time_s=2.0, event="zone_exit", cause="left the exploration zone"),
        SafetyEvent(run_time_s=3.0, event="stop", cause="left the recovery zone: 0.9 m"),
    ])  # fmt: skip
    text = summary_text(run)
    assert "safety events: stop 1, zone_exit (left the exploration zone) 2" in text
    assert "(0, 1, 0 in all)" in text  # falls, recovery-zone exits, tip preemptions


def test_the_summary_counts_the_recoveries_that_passed_over_predicted_tippers(two_runs) -> None:
    import dataclasses

    from rfqd_rt.recovery import with_passed_over

    run = load_run(two_runs[0])
    recoveries = sum(1 for mode in run.modes if mode == "recover")
    assert recoveries >= 2
    assert "predicted to tip" not in summary_text(run)
    episodes = list(run.episodes)
    recovering = [i for i, e in enumerate(episodes) if e.mode == "recover"][:2]
    for i, n in zip(recovering, (2, 3), strict=True):
        episodes[i] = episodes[i].model_copy(
            update={"reason": with_passed_over(episodes[i].reason, n)}
        )
    text = summary_text(dataclasses.replace(run, episodes=episodes))
    assert f"{recoveries} recoveries (2 passing over 5 elites predicted to tip)" in text
