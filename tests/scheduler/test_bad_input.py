"""What a user can hand the commands: every bad file or flag is one line and exit status 2,
never a traceback; a torn or damaged run folder is repaired or refused in one line."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from replay.run_directory import read_metrics
from scheduler.cli import main
from tests.helpers import DATA, free_tcp_endpoint

RECORDED = DATA / "run-2f6bc1a"  # a 12-evaluation RF-QD run (tests/scheduler/test_old_run_folder)


@pytest.fixture
def run(tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    shutil.copytree(RECORDED, folder)
    return folder


def one_line(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("rfqd-rt: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def listen() -> list[str]:
    return ["--set", f'bus.listen=["{free_tcp_endpoint()}"]']


def test_a_config_that_is_not_utf8(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"[run]\nname = '\xff\xfe'\n")
    assert main(["config", "--config", str(bad)]) == 2
    one_line(capsys, str(bad), "not UTF-8")


def test_a_recorded_config_that_is_not_utf8_on_resume_and_in_report(run: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    (run / "config.toml").write_bytes(b"\xff\xfe garbage")
    assert main(["run", "--resume", str(run), *listen()]) == 2
    one_line(capsys, "config.toml", "not UTF-8")
    assert main(["report", str(run)]) == 2
    one_line(capsys, "config.toml", "not UTF-8")


def test_infinity_where_a_finite_number_is_meant(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["run", "--set", "controller.execution_s=inf", "--evaluations", "1"]) == 2
    one_line(capsys, "controller.execution_s = inf", "finite")


@pytest.mark.parametrize("kind", ["file", "unwritable"])
def test_a_run_dir_that_cannot_be_a_run_folder(tmp_path: Path, kind: str, capsys) -> None:  # type: ignore[no-untyped-def]
    import os

    target = tmp_path / "target"
    if kind == "file":
        target.write_text("not a folder")
    else:
        parent = tmp_path / "locked"
        parent.mkdir()
        target = parent / "run"
        if os.geteuid() == 0:  # root writes anywhere: a file in the way of its parent instead
            shutil.rmtree(parent)
            parent.write_text("a file")
        else:
            parent.chmod(0o500)
    args = ["run", "--variant", "random", "--evaluations", "1", "--speed", "max",
            "--run-dir", str(target), *listen()]  # fmt: skip
    assert main(args) == 2
    one_line(capsys, "target" if kind == "file" else "locked")


def test_a_device_this_torch_cannot_use(capsys) -> None:  # type: ignore[no-untyped-def]
    import torch

    if torch.cuda.is_available():
        pytest.skip("this host has CUDA")
    assert main(["run", "--set", "model.device=cuda", "--evaluations", "1", *listen()]) == 2
    one_line(capsys, "model.device = 'cuda'", "no CUDA device")


def test_an_unreadable_checkpoint_is_one_line(run: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    state = run / "checkpoint" / "state.safetensors"
    state.unlink()
    state.mkdir()  # unreadable as a file, for root too
    assert main(["run", "--resume", str(run), *listen()]) == 2
    one_line(capsys, "cannot read the checkpoint")


def test_a_garbled_metrics_value_in_report(run: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    text = (run / "metrics.csv").read_text()
    (run / "metrics.csv").write_text(text.replace(",0.02,", ",zero point two,", 1))
    assert main(["report", str(run)]) == 2
    one_line(capsys, "metrics.csv", "is not a number")


def test_a_recording_of_another_version_reports_what_it_can(run: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    import json

    from replay.mcap_file import McapRecorder, read_recording

    old = read_recording(run / "run.mcap", views=True)
    (run / "run.mcap").unlink()
    recorder = McapRecorder(run / "run.mcap")
    for m in old.messages:
        data = m.data
        if m.key.endswith("/state"):  # a field this version does not know
            data = json.dumps({**json.loads(data), "colour": "red"}).encode()
        recorder.record(m.key, data, schema_name=m.schema_name, schema="{}",
                        log_time_s=m.log_time_s, publish_time_s=m.publish_time_s)  # fmt: skip
    recorder.close()
    assert main(["report", str(run)]) == 0
    assert "messages of another rfqd-rt version left out" in capsys.readouterr().out


@pytest.mark.parametrize("command", ["report", "replay", "check"])
def test_a_corrupted_recording_chunk(run: Path, command: str, capsys) -> None:  # type: ignore[no-untyped-def]
    data = bytearray((run / "run.mcap").read_bytes())
    start = len(data) // 2
    data[start : start + 256] = bytes(b ^ 0xFF for b in data[start : start + 256])
    (run / "run.mcap").write_bytes(bytes(data))
    if command == "check":
        from replay.integrity import check_run

        assert any("damaged" in p for p in check_run(run).problems)
        return
    argv = ["report", str(run)] if command == "report" else ["replay", str(run), "--print"]
    assert main(argv) == 0  # what is readable, with a note
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err


@pytest.mark.slow
def test_a_torn_metrics_row_is_repaired_on_resume(run: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    text = (run / "metrics.csv").read_text()
    (run / "metrics.csv").write_text(text[:-25])  # the last row torn by a crash
    assert main(["run", "--resume", str(run), "--evaluations", "14", *listen()]) == 0
    assert "metrics.csv: kept its 11 whole rows" in capsys.readouterr().out
    rows = read_metrics(run / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == list(range(len(rows)))
    assert int(rows[-1]["evaluations"]) == 14


@pytest.mark.parametrize("damage", ["weights", "transitions"])
def test_a_damaged_checkpoint_file_is_refused_in_one_line(run: Path, damage: str, capsys) -> None:  # type: ignore[no-untyped-def]
    # The fixture was recorded before the checkpoints held these checksums: resume it once,
    # so its checkpoint has them, then damage it.
    assert main(["run", "--resume", str(run), "--evaluations", "13", *listen()]) == 0
    capsys.readouterr()
    if damage == "weights":
        (path,) = (run / "checkpoint").glob("model-v*.safetensors")
    else:
        path = run / "checkpoint" / "transitions.f64"
    data = bytearray(path.read_bytes())
    start = len(data) // 2
    data[start : start + 64] = bytes(b ^ 0xFF for b in data[start : start + 64])
    path.write_bytes(bytes(data))
    assert main(["run", "--resume", str(run), "--evaluations", "14", *listen()]) == 2
    one_line(capsys, path.name, "damaged")
