"""MCAP recording of bus messages, and reading it back even after a crash.

:class:`McapRecorder` writes one MCAP channel per bus key (``rfqd/<robot>/<topic>``), each
message as ``json`` with its topic's ``jsonschema`` schema (so Foxglove shows the fields;
the Foxglove-schema channels beside them are ``protobuf``),
in zstd-compressed chunks. Log time is the run's clock, publish time the message's own;
both in integer nanoseconds as MCAP wants. Binary payloads (model weights, safetensors) go
in as attachments, never into a JSON message. :meth:`McapRecorder.flush_if_due` closes the
chunk in progress once ``flush_interval_s`` of wall time has passed, so a crash loses at
most about that much; :meth:`McapRecorder.close` finishes the file (summary and footer).

:func:`read_recording` reads a finished file or one whose writer was killed (no summary,
a torn last chunk): it yields every message of every complete chunk and says whether the
file ended properly.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

MCAP_MAGIC = b"\x89MCAP0\r\n"  # at both ends of an MCAP file its writer finished

__all__ = [
    "VIEW_SEGMENT",
    "McapRecorder",
    "RecordedAttachment",
    "RecordedMessage",
    "Recording",
    "is_view_key",
    "read_recording",
]

_PROFILE = "rfqd-rt"

# Channels ``rfqd/<robot>/foxglove/...`` hold views derived from the bus messages (Foxglove's
# schemas): a reader of the run's own messages skips them, a replay does not republish them.
VIEW_SEGMENT = "foxglove"


def is_view_key(key: str) -> bool:
    """Whether ``key`` is a derived view channel (``rfqd/<robot>/foxglove/...``)."""
    parts = key.split("/")
    return len(parts) > 3 and parts[2] == VIEW_SEGMENT


def _seconds_to_ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


class McapRecorder:
    """Bus messages into an MCAP file (module docstring). Not thread-safe: the loop's."""

    def __init__(
        self,
        path: Path,
        *,
        flush_interval_s: float = 1.0,
        chunk_size: int = 1 << 20,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s = {flush_interval_s!r}: must be > 0")
        self.path = Path(path)
        self._stream: IO[bytes] = self.path.open("xb")  # never overwrite a recording
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=_PROFILE, library="rfqd-rt")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self._wall = wall
        self._flush_interval_s = flush_interval_s
        self._last_flush = wall()
        self.messages = 0
        self.attachments = 0
        self.closed = False

    def _channel(
        self, key: str, schema_name: str, schema: str | bytes, schema_encoding: str,
        message_encoding: str,
    ) -> int:  # fmt: skip
        channel = self._channels.get(key)
        if channel is None:
            schema_id = self._schemas.get(schema_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=schema_name, encoding=schema_encoding,
                    data=schema.encode() if isinstance(schema, str) else schema,
                )  # fmt: skip
                self._schemas[schema_name] = schema_id
            channel = self._writer.register_channel(
                topic=key, message_encoding=message_encoding, schema_id=schema_id
            )
            self._channels[key] = channel
        return channel

    def record(
        self,
        key: str,
        data: bytes,
        *,
        schema_name: str,
        schema: str | bytes,
        log_time_s: float,
        publish_time_s: float,
        schema_encoding: str = "jsonschema",
        message_encoding: str = "json",
    ) -> None:
        """Append one message on channel ``key``: JSON with its JSON Schema text by default,
        or e.g. ``protobuf`` with a serialised FileDescriptorSet (Foxglove's own schemas).
        The schema is stored once per ``schema_name``, the channel once per key."""
        if self.closed:
            raise RuntimeError(f"recording {self.path} is closed")
        self._sequence += 1
        self._writer.add_message(
            channel_id=self._channel(key, schema_name, schema, schema_encoding, message_encoding),
            log_time=_seconds_to_ns(log_time_s), data=data,
            publish_time=_seconds_to_ns(publish_time_s), sequence=self._sequence,
        )  # fmt: skip
        self.messages += 1
        self.flush_if_due()

    def attach(self, name: str, data: bytes, *, log_time_s: float, media_type: str) -> None:
        """Store a binary payload (e.g. ``model/weights/v3.safetensors``) as an attachment."""
        if self.closed:
            raise RuntimeError(f"recording {self.path} is closed")
        t = _seconds_to_ns(log_time_s)
        self._writer.add_attachment(
            create_time=t, log_time=t, name=name, media_type=media_type, data=data
        )
        self.attachments += 1
        self.flush_if_due()

    def flush_if_due(self) -> bool:
        """Close the chunk in progress if ``flush_interval_s`` has passed; True if it did."""
        now = self._wall()
        if self.closed or now - self._last_flush < self._flush_interval_s:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Write out everything so far (one chunk) and flush the file."""
        self._writer.flush()
        self._last_flush = self._wall()

    def close(self) -> None:
        """Finish the file: last chunk, summary, footer (idempotent)."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    key: str
    schema_name: str
    log_time_s: float
    publish_time_s: float
    data: bytes  # the JSON as recorded


@dataclass(frozen=True, slots=True)
class RecordedAttachment:
    name: str
    log_time_s: float
    media_type: str
    data: bytes


@dataclass
class Recording:
    """What :func:`read_recording` found."""

    messages: list[RecordedMessage]
    attachments: list[RecordedAttachment]
    complete: bool  # False: the writer never finished (a crash); complete chunks kept
    problem: str = ""  # why reading stopped early, when it did
    # Reading stopped early in a file its writer finished (it ends with MCAP's magic): not
    # a crash's torn tail but damage, and what came after it is lost.
    damaged: bool = False


def read_recording(
    path: Path,
    *,
    keep: Callable[[str], bool] | None = None,
    attachments: bool = True,
    views: bool = False,
) -> Recording:
    """Every message and attachment of ``path``, finished or torn (module docstring).

    ``keep(key)`` chooses the channels whose messages are kept (all the bus's by default),
    ``attachments=False`` skips the attachments: a report of an hour-long run needs a few
    topics, not the half-million mocap frames. ``views=True`` also reads the derived view
    channels (:func:`is_view_key`), skipped otherwise.
    """
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    messages: list[RecordedMessage] = []
    found: list[RecordedAttachment] = []
    complete = False
    problem = ""
    with Path(path).open("rb") as stream:
        reader = StreamReader(stream, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    if keep is not None and not keep(channel.topic):
                        continue
                    if not views and is_view_key(channel.topic):
                        continue
                    schema = schemas.get(channel.schema_id)
                    messages.append(
                        RecordedMessage(
                            key=channel.topic, schema_name=schema.name if schema else "",
                            log_time_s=record.log_time / 1e9,
                            publish_time_s=record.publish_time / 1e9, data=bytes(record.data),
                        )
                    )  # fmt: skip
                elif isinstance(record, Attachment) and attachments:
                    found.append(
                        RecordedAttachment(
                            name=record.name, log_time_s=record.log_time / 1e9,
                            media_type=record.media_type, data=bytes(record.data),
                        )
                    )  # fmt: skip
                elif isinstance(record, Footer):
                    complete = True
        except (McapError, EOFError, ValueError, KeyError, struct.error,
                zstandard.ZstdError) as error:  # fmt: skip
            # A torn record at the end of a killed recording; what came before is intact
            # (struct.error: torn within the magic, which mcap unpacks without a check;
            # ZstdError: a damaged chunk that fails to decompress before its CRC is checked).
            problem = f"{type(error).__name__}: {error}".strip()
        damaged = False
        if problem:
            stream.seek(0, 2)
            size = stream.tell()
            stream.seek(max(0, size - len(MCAP_MAGIC)))
            damaged = size > 2 * len(MCAP_MAGIC) and stream.read() == MCAP_MAGIC
    return Recording(messages=messages, attachments=found, complete=complete, problem=problem,
                     damaged=damaged)  # fmt: skip
