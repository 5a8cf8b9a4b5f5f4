"""A run's recording: every in-process bus message into ``run.mcap``, one metrics row per
execution into ``metrics.csv``, the resolved config into ``config.toml`` (segment ``k`` of
a resumed run: ``run-<k>.mcap`` and ``config-<k>.toml``, the same ``metrics.csv``).

:class:`RunRecorder` subscribes to the daemon's own bus (so it sees exactly what the tasks
publish, in order) and writes with the loop's clock as MCAP log time and the message's
own time (:func:`rfqd_rt.messages.message_time_s`) as publish time. The streams are
thinned to ``recording.rates`` (e.g. mocap at 25 of its 100 Hz: the bus is not); model
weights (without optimiser state) go in as attachments
``model/weights/v<version>.safetensors`` for the first and every
``recording.weights_every``-th version (the checkpoint keeps the latest). ``run.mcap`` is
flushed at least every ``recording.flush_interval_s`` while messages arrive, and the
heartbeat guarantees one a second, so a crash loses about a second;
:meth:`RunRecorder.close` finishes it.
"""

from __future__ import annotations

import json
from collections.abc import Callable

from replay.mcap_file import McapRecorder, read_recording
from replay.run_directory import MetricsCsv, RunDirectory, read_metrics
from rfqd_rt import messages as msg
from rfqd_rt.config import ExperimentConfig, config_to_mapping
from scheduler.foxglove.scene import scene_for
from scheduler.protocol import topics
from scheduler.runtime.bus import Bus, Subscription

__all__ = ["RunRecorder"]


class RunRecorder:
    """Records one run into its :class:`~replay.run_directory.RunDirectory`."""

    def __init__(
        self,
        run_dir: RunDirectory,
        config: ExperimentConfig,
        bus: Bus,
        *,
        clock: Callable[[], float],
        segment: int = 1,
        on_failure: Callable[[str], None] = lambda problem: None,
    ) -> None:
        self.run_dir = run_dir
        self._segment = segment
        run_dir.write_config(config_to_mapping(config), segment)
        self._bus = bus
        self._clock = clock  # the run's clock: run time over all segments (s)
        self._mcap = (
            McapRecorder(
                run_dir.segment_path(segment), flush_interval_s=config.recording.flush_interval_s
            )
            if config.recording.mcap
            else None
        )
        self._metrics = MetricsCsv(run_dir.metrics_path)
        self._schemas = {topic: msg.json_schema(cls) for topic, cls in topics.TOPICS.items()}
        self._episode: msg.EpisodeMessage | None = None
        # Foxglove's schemas beside ours (recording.foxglove), made from what is recorded:
        # the streams at their recorded rates, so the view costs what the recording does.
        self._scene = (
            scene_for(config.run.name, config.foxglove) if config.recording.foxglove else None
        )
        self._model_version = 0
        self._weights_every = config.recording.weights_every
        self._min_gap_s = {t: 1.0 / hz for t, hz in config.recording.stream_rates_hz().items()}
        self._next_due_s: dict[str, float] = {}
        self.thinned = 0  # stream messages not recorded (recording.rates)
        self._on_failure = on_failure
        self.failure: str | None = None  # the disk refused a write: recording stopped
        self.recorded = 0  # messages written
        # In-process: what the daemon publishes. Remote: only what others send it (operator
        # commands, the learner's answers).
        self._subscriptions: list[Subscription] = [
            bus.subscribe(cls, self._on_message, remote=cls.origin != "daemon")
            for cls in topics.TOPICS.values()
        ]
        self._subscriptions.append(
            bus.subscribe_local_bytes(topics.WEIGHTS_TOPIC, self._on_weights)
        )

    def _record(self, message: msg.Message) -> float:
        now = self._clock()
        if self._mcap is not None:
            published = msg.message_time_s(message)
            self._mcap.record(
                self._bus.key(message.topic), message.wire,
                schema_name=f"rfqd_rt.{type(message).__name__}",
                schema=self._schemas[message.topic], log_time_s=now,
                publish_time_s=now if published is None else published,
            )  # fmt: skip
            if self._scene is not None:
                for view in self._scene.translate(message, now):
                    json_view = view.schema.encoding == "jsonschema"
                    self._mcap.record(
                        view.topic, view.data, schema_name=view.schema.name,
                        schema=view.schema.data, log_time_s=now, publish_time_s=now,
                        schema_encoding=view.schema.encoding,
                        message_encoding="json" if json_view else "protobuf",
                    )  # fmt: skip
        return now

    def _on_message(self, message: msg.Message) -> None:
        gap = self._min_gap_s.get(message.topic)
        if gap is not None:
            # On a grid of 1/rate (messages arrive on the physics steps, not on the rate's):
            # the first at or past each grid time is recorded.
            now = self._clock()
            due = self._next_due_s.get(message.topic, now)
            if now < due - 1e-9:
                self.thinned += 1
                return
            self._next_due_s[message.topic] = due + gap if due + gap > now else now + gap
        if self.failure is not None:
            return
        # Not timed here: two clock reads per message cost more than some messages' writing
        # (bench/perf/recording.py times a subclass instead).
        try:
            self._on_bus_message(message)
        except OSError as err:  # never into the publishing task: the robot comes first
            self._failed(err)
        finally:
            self.recorded += 1

    def _failed(self, err: OSError) -> None:
        self.failure = (
            f"recording: cannot write to {self.run_dir.path}: {err.strerror or err} "
            "(what was recorded so far is readable)"
        )
        self._on_failure(self.failure)

    def _on_bus_message(self, message: msg.Message) -> None:
        now = self._record(message)
        if isinstance(message, msg.ModelMessage):
            self._model_version = message.version
        elif isinstance(message, msg.EpisodeMessage):
            self._episode = message
        elif isinstance(message, msg.ArchiveMessage) and self._episode is not None:
            # The recording first: a row in metrics.csv then says the episode is in the
            # MCAP too, and a crash loses at most the checkpoint's last episode from both
            # (which the resume records again). At --speed max a second of flush interval
            # is several executions (found by bench/reliability/chaos.py); one chunk per execution.
            if self._mcap is not None:
                self._mcap.flush()
            self._metrics.append(_metrics_row(self._episode, message, run_time_s=now))
            self._episode = None

    def restore_episode(self, episode_json: str, archive_json: str, *, run_time_s: float) -> bool:
        """Record the checkpoint's last episode (which ended at ``run_time_s``) where the
        crashed segment did not get to it: it is published after the checkpoint commits,
        and a crash can lose it from ``metrics.csv`` (not written yet) or from the
        recording (not flushed yet) independently. Returns True if anything was missing."""
        episode = msg.EpisodeMessage.model_validate_json(episode_json)
        archive = msg.ArchiveMessage.model_validate_json(archive_json)
        rows = read_metrics(self.run_dir.metrics_path)
        in_metrics = bool(rows) and int(rows[-1]["episode"]) >= episode.index
        in_recording = self._mcap is None or self._recorded_before(episode.index)
        if not in_recording:
            self._record(episode)
            self._record(archive)
        if not in_metrics:
            self._metrics.append(_metrics_row(episode, archive, run_time_s=run_time_s))
        self._episode = None
        return not (in_metrics and in_recording)

    def _recorded_before(self, index: int) -> bool:
        """Whether an earlier segment's recording (what of it is readable) holds episode
        ``index``: the latest episode it holds is at least that one."""
        for path in reversed(self.run_dir.segments()):
            if path == self.run_dir.segment_path(self._segment):
                continue
            try:
                recording = read_recording(
                    path, keep=lambda key: key.endswith("/episode"), attachments=False
                )
            except Exception:  # unreadable: count it as lacking the episode
                return False
            if recording.messages:
                return json.loads(recording.messages[-1].data)["index"] >= index
        return False

    def _on_weights(self, data: bytes) -> None:
        if self._model_version % self._weights_every != 0 and self._model_version != 1:
            return
        if self._mcap is not None and self.failure is None:
            try:
                self._mcap.attach(
                    f"model/weights/v{self._model_version}.safetensors", data,
                    log_time_s=self._clock(), media_type="application/vnd.safetensors",
                )  # fmt: skip
            except OSError as err:
                self._failed(err)

    def close(self) -> None:
        """Finish ``run.mcap`` and ``metrics.csv`` (idempotent)."""
        for subscription in self._subscriptions:
            subscription.close()
        self._subscriptions.clear()
        try:
            if self._mcap is not None:
                self._mcap.close()
            self._metrics.close()
        except OSError as err:  # a full disk at the very end: say so, do not crash
            if self.failure is None:
                self._failed(err)


def _metrics_row(
    episode: msg.EpisodeMessage, archive: msg.ArchiveMessage, *, run_time_s: float
) -> dict:
    return {
        "episode": episode.index, "evaluations": archive.evaluations, "outcome": episode.outcome,
        "mode": episode.mode, "reason": episode.reason, "verdict": episode.verdict,
        "fitness": episode.fitness, "descriptor_x_m": episode.descriptor_m[0],
        "descriptor_y_m": episode.descriptor_m[1], "end_x_m": episode.end.x_m,
        "end_y_m": episode.end.y_m, "start_s": episode.start_s, "end_s": episode.end_s,
        "run_time_s": run_time_s,
        "archive_size": archive.size, "coverage": archive.coverage, "qd_score": archive.qd_score,
        "max_fitness": archive.max_fitness, "mean_fitness": archive.mean_fitness,
        "model_version": episode.model_version,
    }  # fmt: skip
