"""scheduler.recorder: a whole run's recording, read with the official mcap reader."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from replay.mcap_file import is_view_key
from replay.run_directory import RunDirectory, read_metrics
from rfqd_rt import messages as msg
from scheduler.protocol import topics
from scheduler.session import Session
from scheduler.simulated_run import run_simulated_session
from tests.helpers import small_rfqd_config


def test_every_published_message_is_recorded_with_a_schema_and_decodes_back(
    tmp_path: Path,
) -> None:
    published: list[msg.Message] = []

    def capture(session: Session) -> None:
        for cls in topics.TOPICS.values():
            session.bus.subscribe(cls, published.append, remote=False)

    directory = RunDirectory.at(tmp_path / "run")
    # Every stream at full rate, every model version: exactly what was published.
    config = small_rfqd_config(
        "run.evaluations=4", "recording.rates=[]", "recording.weights_every=1"
    )
    run_simulated_session(config, run_dir=directory, on_start=capture)
    decoded: list[msg.Message] = []
    seen = set()
    with directory.mcap_path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None  # finished properly
        for channel in summary.channels.values():
            if is_view_key(channel.topic):  # Foxglove's schemas beside ours: test_foxglove
                continue
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data)["properties"]
        for _, channel, message in reader.iter_messages(log_time_order=False):
            if is_view_key(channel.topic):
                continue
            topic = channel.topic.removeprefix("rfqd/qutee/")
            seen.add(topic)
            decoded.append(topics.TOPICS[topic].model_validate_json(message.data))
        attachments = list(reader.iter_attachments())
    assert decoded == published
    assert {"mocap", "state", "joints", "command", "episode", "transitions", "archive",
            "model", "candidates", "status"} <= seen  # fmt: skip
    assert any(a.name.startswith("model/weights/v") for a in attachments)
    assert len(read_metrics(directory.metrics_path)) == 4


def test_streams_are_thinned_to_their_rates_and_weights_kept_every_nth_version(
    tmp_path: Path,
) -> None:
    published: list[msg.Message] = []

    def capture(session: Session) -> None:
        for cls in (msg.MocapMessage, msg.StateMessage, msg.JointsMessage, msg.EpisodeMessage):
            session.bus.subscribe(cls, published.append, remote=False)

    directory = RunDirectory.at(tmp_path / "run")
    config = small_rfqd_config(
        "run.evaluations=7", 'recording.rates=["mocap=20", "joints=5"]',
        "recording.weights_every=2",
    )  # fmt: skip
    summary = run_simulated_session(config, run_dir=directory, on_start=capture)
    counts: dict[str, int] = {}
    with directory.mcap_path.open("rb") as f:
        reader = make_reader(f)
        for _, channel, _message in reader.iter_messages(log_time_order=False):
            topic = channel.topic.removeprefix("rfqd/qutee/")
            counts[topic] = counts.get(topic, 0) + 1
        weights = sorted(a.name for a in reader.iter_attachments())
    span = summary.simulated_s
    assert counts["mocap"] == pytest.approx(20 * span, rel=0.05)  # of ~100 a second
    assert counts["joints"] <= 5 * span + 1
    assert counts["state"] == sum(isinstance(m, msg.StateMessage) for m in published)  # unthinned
    assert counts["episode"] == 7
    # The first model and every second one; the checkpoint has the latest.
    versions = [
        int(n.removeprefix("model/weights/v").removesuffix(".safetensors")) for n in weights
    ]
    assert versions == [v for v in range(1, summary.model_version + 1) if v == 1 or v % 2 == 0]
    assert len(list(directory.checkpoint_path.glob("model-v*.safetensors"))) == 1
