"""scheduler.tools.playback and `rfqd-rt replay`: a recording back out, timed or printed."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from replay.mcap_file import McapRecorder, RecordedMessage
from rfqd_rt import messages as msg
from rfqd_rt.config import BusConfig
from scheduler.cli import main
from scheduler.runtime.bus import Bus, open_zenoh
from scheduler.tools.playback import load_for_replay, republish
from tests.helpers import free_tcp_endpoint


def write_recording(path: Path, *, finish: bool = True) -> None:
    recorder = McapRecorder(path, flush_interval_s=1e-9)  # every message its own chunk
    for i, command in enumerate(["pause", "resume", "stop"]):
        message = msg.ControlMessage(command=command)
        recorder.record(
            "rfqd/q/control", message.model_dump_json().encode(), schema_name="ControlMessage",
            schema=msg.json_schema(msg.ControlMessage), log_time_s=10.0 + i,
            publish_time_s=10.0 + i,
        )  # fmt: skip
    status = msg.StatusMessage(
        time_s=12.5, heartbeat=1, mode="explore", evaluations=0, preempted=0, uptime_s=1.0,
        model_version=0, dropped_messages=0,
    )  # fmt: skip
    recorder.record(
        "rfqd/q/status", status.model_dump_json().encode(), schema_name="StatusMessage",
        schema=msg.json_schema(msg.StatusMessage), log_time_s=12.5, publish_time_s=12.5,
    )  # fmt: skip
    if finish:
        recorder.close()


def test_print_dumps_json_lines_filtered_by_topic(tmp_path: Path, capsys) -> None:
    write_recording(tmp_path / "run.mcap")
    assert main(["replay", str(tmp_path), "--print", "--topics", "control"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["message"]["command"] for line in lines] == ["pause", "resume", "stop"]
    assert [line["log_time_s"] for line in lines] == [10.0, 11.0, 12.0]


def test_a_topic_no_segment_recorded_is_a_clear_error(tmp_path: Path, capsys) -> None:
    write_recording(tmp_path / "run.mcap")
    assert main(["replay", str(tmp_path), "--print", "--topics", "control", "sttaus"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # nothing printed of the topics that are there either
    assert captured.err.strip() == (
        "rfqd-rt: error: no messages of topic 'sttaus' in the recording; it has control, status"
    )


def test_a_killed_recording_replays_its_complete_chunks(tmp_path: Path, capsys) -> None:
    write_recording(tmp_path / "run.mcap", finish=False)
    assert main(["replay", str(tmp_path / "run.mcap"), "--print"]) == 0
    captured = capsys.readouterr()
    assert "was not finished" in captured.err
    assert len(captured.out.splitlines()) == 4


def test_a_missing_recording_is_a_clear_error(tmp_path: Path, capsys) -> None:
    assert main(["replay", str(tmp_path / "nope.mcap"), "--print"]) == 2
    assert (
        capsys.readouterr().err.strip()
        == f"rfqd-rt: error: no recording at {tmp_path / 'nope.mcap'}"
    )


def test_a_file_that_is_not_a_recording_is_a_clear_error(tmp_path: Path, capsys) -> None:
    # A run's metrics.csv given for its run.mcap was "replayed" as a torn recording: 0
    # messages and a note, exit 0. A recording torn before its header is still torn.
    csv = tmp_path / "metrics.csv"
    csv.write_text("episode,evaluations\n1,1\n")
    assert main(["replay", str(csv), "--print"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"rfqd-rt: error: {csv} is not an MCAP recording: give a run folder or its run.mcap"
    )
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(b"\x89MCA")
    assert main(["replay", str(torn), "--print"]) == 0
    assert "was not finished" in capsys.readouterr().err


def test_republish_keeps_the_spacing_divided_by_speed() -> None:
    messages = [
        RecordedMessage(key="rfqd/q/control", schema_name="", log_time_s=t, publish_time_s=t,
                        data=b'{"command": "pause"}')
        for t in (10.0, 11.0, 13.0)
    ]  # fmt: skip
    clock = [0.0]
    waits: list[float] = []

    def sleep(seconds: float) -> None:
        waits.append(seconds)
        clock[0] += seconds

    class Sink:
        def declare_publisher(self, key, **kwargs):
            return self

        def put(self, data, **kwargs) -> None:
            pass

        def undeclare(self) -> None:
            pass

    assert republish(Sink(), messages, speed=2.0, sleep=sleep, wall=lambda: clock[0]) == 3
    assert waits == [0.5, 1.0]
    with pytest.raises(ValueError, match="speed"):
        republish(Sink(), messages, speed=0.0)


def test_republished_messages_reach_a_subscriber(tmp_path: Path) -> None:
    write_recording(tmp_path / "run.mcap")
    _, messages = load_for_replay(tmp_path / "run.mcap")
    endpoint = free_tcp_endpoint()

    async def main_() -> list[str]:
        loop = asyncio.get_running_loop()
        received: list[str] = []
        all_three = asyncio.Event()

        def on_control(message: msg.ControlMessage) -> None:
            received.append(message.command)
            if len(received) == 3:
                all_three.set()

        listener_config = BusConfig(listen=(endpoint,))
        replayer_config = BusConfig(listen=(), connect=(endpoint,))
        with open_zenoh(listener_config) as listener, open_zenoh(replayer_config) as replayer:
            bus = Bus("q", session=listener, loop=loop)
            bus.subscribe(msg.ControlMessage, on_control, local=False)
            probe = Bus("q", session=replayer, loop=loop)
            async with asyncio.timeout(10):  # a bound, not a timing under test
                while not probe.has_subscriber("control"):  # noqa: ASYNC110 (zenoh's state)
                    await asyncio.sleep(0.005)
                republish(replayer, messages, speed=float("inf"))
                await all_three.wait()
            probe.close()
            bus.close()
        return received

    assert asyncio.run(main_()) == ["pause", "resume", "stop"]
