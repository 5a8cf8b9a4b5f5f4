"""scheduler.cli: the commands as a user types them."""

from __future__ import annotations

import csv
import json
import math
import tomllib

import pytest

from replay.mcap_file import read_recording
from rfqd_rt.config import ExperimentConfig, config_from_mapping
from scheduler.cli import build_parser, main, parse_duration_s, parse_speed


def test_run_prints_each_execution_and_a_summary(capsys, run_flags, tmp_path) -> None:
    assert main(["run", "--speed", "max", "--evaluations", "2", "--seed", "1", *run_flags]) == 0
    out = capsys.readouterr().out.splitlines()
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert out[0] == f"run directory: {run_dir}"
    assert run_dir.name.endswith("-rfqd-s1")
    assert out[1].startswith("eval    1  explore random start")
    assert out[2].startswith("eval    2  explore random start")
    assert out[-1].startswith("stopped after 2 evaluations: evaluation budget reached")
    # The run is recorded: its config, every message, one metrics row per execution.
    config = tomllib.loads((run_dir / "config.toml").read_text())
    assert config["run"]["seed"] == 1
    recording = read_recording(run_dir / "run.mcap")
    assert recording.complete
    keys = {m.key for m in recording.messages}
    assert {"rfqd/qutee/episode", "rfqd/qutee/state", "rfqd/qutee/status"} <= keys
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert [r["evaluations"] for r in rows] == ["1", "2"]
    assert rows[-1]["archive_size"] == "2"


def test_a_used_run_dir_is_refused(capsys, run_flags, tmp_path) -> None:
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "run.mcap").write_bytes(b"")
    assert main(["run", "--evaluations", "1", "--run-dir", str(taken), *run_flags]) == 2
    assert capsys.readouterr().err.strip() == (
        f"rfqd-rt: error: run directory {taken} is not empty: choose a new one, "
        "or continue that run with --resume"
    )


def test_run_is_reproducible_with_a_seed(capsys, run_flags) -> None:
    # Sequential: the concurrent schedule's timing depends on how fast the machine trains.
    args = [
        "run",
        "--speed",
        "max",
        "--evaluations",
        "1",
        "--seed",
        "3",
        "--schedule",
        "sequential",
    ]
    main([*args, *run_flags])
    first = capsys.readouterr().out.splitlines()[1]
    main([*args, *run_flags])
    assert capsys.readouterr().out.splitlines()[1] == first


def test_run_help_documents_every_flag(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    help_text = capsys.readouterr().out
    for flag in ("--config", "--set", "--variant", "--robot", "--seed", "--evaluations",
                 "--duration", "--speed"):  # fmt: skip
        assert flag in help_text


def test_one_flag_names_the_daemon_everywhere_and_the_old_spellings_still_work(
    capsys, monkeypatch
) -> None:
    import scheduler.tools.monitor as monitor_module

    sent: list[tuple[str, str]] = []
    monkeypatch.setattr(
        monitor_module, "send_command", lambda bus, robot, command: sent.append((robot, command))
    )
    assert main(["continue", "--name", "arena-a"]) == 0
    # The old `resume` and `--robot NAME` work, with a note; on the bus it is still "resume".
    assert main(["resume", "--robot", "arena-b"]) == 0
    assert sent == [("arena-a", "resume"), ("arena-b", "resume")]
    assert "--robot NAME is now --name NAME" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--help"])
    listed = capsys.readouterr().out
    assert "continue" in listed
    assert " resume " not in listed
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "(run.name)" in capsys.readouterr().out


def test_config_command_prints_the_resolved_config(capsys) -> None:
    assert main(["config", "--set", "zones.beta_m=0.25"]) == 0
    printed = config_from_mapping(tomllib.loads(capsys.readouterr().out))
    assert printed.zones.beta_m == 0.25
    assert printed.run == ExperimentConfig().run


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--set", "zones.beta_m=2.0"], "zones.beta_m = 2.0: must be < zones.exploration"),
        (["run", "--config", "/nonexistent/x.toml"], "cannot read config /nonexistent/x.toml"),
        (
            ["run", "--variant", "best"],
            "run.variant = 'best': must be one of 'rfqd', 'no-da'",
        ),
        (["run", "--evaluations", "-3"], "run.evaluations = -3: must be >= 0"),
    ],
)
def test_errors_are_one_line_and_exit_2(capsys, argv: list[str], message: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("rfqd-rt: error: ")
    assert message in err[0]


def test_a_config_file_is_read(tmp_path, capsys) -> None:
    path = tmp_path / "exp.toml"
    path.write_text("[zones]\nbeta_m = 0.1\n")
    assert main(["config", "--config", str(path)]) == 0
    assert "beta_m = 0.1" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("90", 90.0),
        ("90s", 90.0),
        ("10m", 600.0),
        ("2h", 7200.0),
        ("1h30m", 5400.0),
        ("1.5h", 5400.0),
    ],
)
def test_durations(text: str, seconds: float) -> None:
    assert parse_duration_s(text) == seconds


@pytest.mark.parametrize("text", ["", "abc", "10x", "h"])
def test_bad_durations(text: str) -> None:
    with pytest.raises(Exception, match="invalid duration"):
        parse_duration_s(text)


def test_speeds() -> None:
    assert math.isinf(parse_speed("max"))
    assert parse_speed("4") == 4.0
    for bad in ("0", "-1", "fast", "nan"):
        with pytest.raises(Exception, match="invalid speed"):
            parse_speed(bad)


def test_bad_flag_value_is_reported_by_argparse(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(["run", "--speed", "fast"])
    assert info.value.code == 2
    assert "invalid speed 'fast'" in capsys.readouterr().err


def test_run_can_log_json_lines(capsys, run_flags) -> None:
    assert main(["run", "--speed", "max", "--evaluations", "2", "--log", "json", *run_flags]) == 0
    *events, summary = capsys.readouterr().out.splitlines()
    records = [json.loads(line) for line in events]
    assert [r["topic"] for r in records] == ["episode", "archive", "episode", "archive"]
    assert records[0]["key"] == "rfqd/qutee/episode"
    assert records[0]["message"]["outcome"] == "completed"
    assert records[-1]["message"]["evaluations"] == 2
    assert summary.startswith("stopped after 2 evaluations")
