"""scheduler.cli: the commands as a user types them."""

from __future__ import annotations

import json
import math
import tomllib

import pytest
from conftest import ANY_PORT

from rfqd_rt.config import ExperimentConfig, config_from_mapping
from scheduler.cli import build_parser, main, parse_duration_s, parse_speed


def test_run_prints_each_execution_and_a_summary(capsys) -> None:
    assert main(["run", "--speed", "max", "--evaluations", "2", "--seed", "1", *ANY_PORT]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("eval    1  explore random start")
    assert out[1].startswith("eval    2  explore random start")
    assert out[-1].startswith("stopped after 2 evaluations: evaluation budget reached")


def test_run_is_reproducible_with_a_seed(capsys) -> None:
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
    main([*args, *ANY_PORT])
    first = capsys.readouterr().out.splitlines()[0]
    main([*args, *ANY_PORT])
    assert capsys.readouterr().out.splitlines()[0] == first


def test_run_help_documents_every_flag(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    help_text = capsys.readouterr().out
    for flag in ("--config", "--set", "--variant", "--robot", "--seed", "--evaluations",
                 "--duration", "--speed"):  # fmt: skip
        assert flag in help_text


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


def test_run_can_log_json_lines(capsys) -> None:
    assert main(["run", "--speed", "max", "--evaluations", "2", "--log", "json", *ANY_PORT]) == 0
    *events, summary = capsys.readouterr().out.splitlines()
    records = [json.loads(line) for line in events]
    assert [r["topic"] for r in records] == ["episode", "archive", "episode", "archive"]
    assert records[0]["key"] == "rfqd/qutee/episode"
    assert records[0]["message"]["outcome"] == "completed"
    assert records[-1]["message"]["evaluations"] == 2
    assert summary.startswith("stopped after 2 evaluations")
