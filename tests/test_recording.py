"""scheduler.recording: a whole run's recording, read with the official mcap reader."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import small_rfqd_config
from mcap.reader import make_reader

from replay.run_directory import RunDirectory, read_metrics
from scheduler import messages as msg
from scheduler.session import Session
from scheduler.simulated_run import run_simulated_session


def test_every_published_message_is_recorded_with_a_schema_and_decodes_back(
    tmp_path: Path,
) -> None:
    published: list[msg.Message] = []

    def capture(session: Session) -> None:
        for cls in msg.TOPICS.values():
            session.bus.subscribe(cls, published.append, remote=False)

    directory = RunDirectory.at(tmp_path / "run")
    run_simulated_session(
        small_rfqd_config("run.evaluations=4"), run_dir=directory, on_start=capture
    )
    decoded: list[msg.Message] = []
    topics = set()
    with directory.mcap_path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None  # finished properly
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data)["properties"]
        for _, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic.removeprefix("rfqd/qutee/")
            topics.add(topic)
            decoded.append(msg.TOPICS[topic].model_validate_json(message.data))
        attachments = list(reader.iter_attachments())
    assert decoded == published
    assert {"mocap", "state", "joints", "command", "episode", "transitions", "archive",
            "model", "candidates", "status"} <= topics  # fmt: skip
    assert any(a.name.startswith("model/weights/v") for a in attachments)
    assert len(read_metrics(directory.metrics_path)) == 4
