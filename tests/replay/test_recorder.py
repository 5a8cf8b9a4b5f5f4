"""replay.mcap_file: MCAP with JSON Schema channels, flushing, and reading torn files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from replay.mcap_file import McapRecorder, read_recording
from rfqd_rt import messages as msg
from tests.helpers import ROOT


class FakeWall:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def control(command: str) -> msg.ControlMessage:
    return msg.ControlMessage(command=command, sender="test")


def record(recorder: McapRecorder, key: str, message: msg.Message, t_s: float) -> None:
    recorder.record(
        key, message.model_dump_json().encode(), schema_name=type(message).__name__,
        schema=msg.json_schema(type(message)), log_time_s=t_s, publish_time_s=t_s - 0.001,
    )  # fmt: skip


def test_a_finished_recording_reads_back_in_mcap_and_here(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    recorder = McapRecorder(path)
    pose = msg.PoseMessage(x_m=0.1, y_m=-0.2, yaw_rad=0.3)
    safety = msg.SafetyMessage(time_s=2.0, event="stop", cause="fall", pose=pose)
    record(recorder, "rfqd/q/control", control("pause"), 1.0)
    record(recorder, "rfqd/q/safety", safety, 2.0)
    record(recorder, "rfqd/q/control", control("resume"), 3.0)
    recorder.attach("model/weights/v1.safetensors", b"\x01\x02", log_time_s=2.5,
                    media_type="application/octet-stream")  # fmt: skip
    recorder.close()
    recorder.close()  # idempotent

    found = read_recording(path)
    assert found.complete
    assert found.problem == ""
    assert [m.key for m in found.messages] == ["rfqd/q/control", "rfqd/q/safety", "rfqd/q/control"]
    assert [m.log_time_s for m in found.messages] == [1.0, 2.0, 3.0]
    assert found.messages[1].publish_time_s == pytest.approx(1.999)
    assert msg.SafetyMessage.model_validate_json(found.messages[1].data) == safety
    assert found.attachments[0].data == b"\x01\x02"

    # The official reader agrees: one channel per key, JSON with a jsonschema schema.
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        assert sorted(c.topic for c in summary.channels.values()) == [
            "rfqd/q/control", "rfqd/q/safety",
        ]  # fmt: skip
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas["SafetyMessage"].encoding == "jsonschema"
        assert json.loads(schemas["SafetyMessage"].data) == json.loads(
            msg.json_schema(msg.SafetyMessage)
        )
        assert all(i.compression == "zstd" for i in summary.chunk_indexes)
        assert sum(1 for _ in reader.iter_messages()) == 3


def test_a_killed_writer_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    wall = FakeWall()
    recorder = McapRecorder(path, flush_interval_s=1.0, wall=wall)
    for i in range(20):
        wall.t = 0.25 * i
        record(recorder, "rfqd/q/control", control("pause"), float(i))
    # Killed here: finish() never runs. Messages 0-16 went out with the flush at t = 4.0 s
    # (message 16); 17-19 (the last 0.75 s) were still in the chunk in progress.
    found = read_recording(path)
    assert not found.complete
    assert [m.log_time_s for m in found.messages] == [float(i) for i in range(17)]


def test_a_torn_last_chunk_keeps_every_complete_one(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    wall = FakeWall()
    recorder = McapRecorder(path, flush_interval_s=1.0, wall=wall)
    for i in range(10):
        wall.t = 1.0 * i  # one chunk per message
        record(recorder, "rfqd/q/control", control("stop"), float(i))
    recorder.close()
    torn = tmp_path / "torn.mcap"
    data = path.read_bytes()
    whole = read_recording(path)
    # Cut inside the data section, well before the summary: the last chunks are torn.
    torn.write_bytes(data[: len(data) // 2])
    found = read_recording(torn)
    assert not found.complete
    assert found.problem
    assert 0 < len(found.messages) < len(whole.messages)
    assert [m.data for m in found.messages] == [
        m.data for m in whole.messages[: len(found.messages)]
    ]


def test_flush_if_due_follows_the_interval(tmp_path: Path) -> None:
    wall = FakeWall()
    recorder = McapRecorder(tmp_path / "run.mcap", flush_interval_s=1.0, wall=wall)
    wall.t = 0.99
    assert not recorder.flush_if_due()
    wall.t = 1.0
    assert recorder.flush_if_due()
    wall.t = 1.5
    assert not recorder.flush_if_due()
    recorder.close()
    with pytest.raises(ValueError, match="flush_interval_s"):
        McapRecorder(tmp_path / "other.mcap", flush_interval_s=0)


def test_a_recording_is_never_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    McapRecorder(path).close()
    with pytest.raises(FileExistsError):
        McapRecorder(path)


def test_a_closed_recorder_refuses_messages(tmp_path: Path) -> None:
    recorder = McapRecorder(tmp_path / "run.mcap")
    recorder.close()
    with pytest.raises(RuntimeError, match="is closed"):
        record(recorder, "rfqd/q/control", control("pause"), 1.0)


_KILLED_WRITER = """
import sys, time
from pathlib import Path
from replay.mcap_file import McapRecorder
wall = [0.0]
recorder = McapRecorder(Path(sys.argv[1]), flush_interval_s=1.0, wall=lambda: wall[0])
for i in range(20):
    wall[0] = 0.25 * i  # four messages a second of (simulated) wall time
    recorder.record("rfqd/q/control", b'{"command": "pause", "sender": "test"}',
                    schema_name="ControlMessage", schema="{}", log_time_s=float(i),
                    publish_time_s=float(i))
print("written", flush=True)
time.sleep(600)
"""


def test_a_writer_killed_with_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys

    path = tmp_path / "run.mcap"
    writer = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], cwd=ROOT,
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert writer.stdout is not None
        assert writer.stdout.readline().strip() == "written"
        writer.send_signal(signal.SIGKILL)
        writer.wait(timeout=60)
    finally:
        writer.kill()
    assert writer.returncode == -signal.SIGKILL
    found = read_recording(path)
    assert not found.complete
    # The last flush was at 4.0 s of wall time (message 16): 17-19, the last 0.75 s, are lost.
    assert [m.log_time_s for m in found.messages] == [float(i) for i in range(17)]
