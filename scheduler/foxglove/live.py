"""The live Foxglove view: a Foxglove WebSocket server fed from a bus.

:class:`FoxgloveServer` is ``foxglove-sdk``'s own server (the vendor's implementation of
the Foxglove WebSocket protocol; nothing of the protocol is written here) with one channel
per :func:`scheduler.foxglove.scene.foxglove_channels` entry. It runs on the SDK's own
threads: :meth:`FoxgloveServer.publish` queues the encoded bytes and returns (a few tens of
microseconds a message, measured), so the control loop never waits on a slow client; the SDK
drops a slow client's oldest messages instead.

Two ways to feed it:

- in the daemon (``[foxglove] enabled = true``): :class:`FoxgloveFeed` subscribes to the
  daemon's own bus, in process, as the recorder does;
- as a bridge (``rfqd-rt foxglove``, :func:`run_bridge`): a zenoh client that subscribes to
  ``rfqd/<robot>/**`` of a daemon (or of ``rfqd-rt replay``) on any machine, so watching a
  robot never touches its daemon.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import threading
from collections.abc import Iterable
from typing import TextIO

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from rfqd_rt import messages as msg
from rfqd_rt.config import BusConfig, FoxgloveConfig
from scheduler.foxglove.scene import (
    FoxgloveOutput,
    FoxgloveScene,
    foxglove_channels,
    scene_for,
)
from scheduler.protocol import topics
from scheduler.runtime.bus import Bus, BusError, Subscription, open_zenoh

__all__ = ["FoxgloveFeed", "FoxgloveServer", "FoxgloveServerError", "run_bridge"]


class FoxgloveServerError(BusError):
    """The Foxglove server could not start (one line: where, and why). A network endpoint
    that cannot be opened, as a bus one: the CLI reports both alike."""


class FoxgloveServer:
    """A Foxglove WebSocket server with ``robot``'s channels, on ``host:port`` (port 0: any
    free one, see :attr:`port`).

    Raises:
        FoxgloveServerError: the address cannot be bound (taken, or not this host's).
    """

    def __init__(self, robot: str, *, host: str, port: int, name: str = "rfqd-rt") -> None:
        self._host = host
        self._context = foxglove.Context()
        self._channels = {
            topic: foxglove.Channel(
                topic, schema=schema, context=self._context,
                message_encoding="json" if schema.encoding == "jsonschema" else "protobuf",
            )
            for topic, schema in foxglove_channels(robot).items()
        }  # fmt: skip
        # The newest message of each latch key (zones, each trail segment, archive, URDF) by
        # topic, re-sent when a client subscribes: else a late client sees no robot for a while.
        self._latched: dict[str, dict[str, tuple[bytes, int]]] = {}
        self._lock = threading.Lock()  # the SDK calls the listener on its own threads
        self.published = 0
        self.listener = _Resender(self)
        try:
            self._server = foxglove.start_server(
                name=f"{name} {robot}", host=host, port=port, context=self._context,
                server_listener=self.listener,
            )  # fmt: skip
        except RuntimeError as err:
            why = str(err).removeprefix("FoxgloveError: ")
            raise FoxgloveServerError(
                f"foxglove: cannot serve on {host}:{port}: {why} (another daemon or bridge "
                "there? set foxglove.port to a free port, or 0 for any)"
            ) from None

    @classmethod
    def start(cls, robot: str, config: FoxgloveConfig) -> FoxgloveServer:
        """The server ``[foxglove]`` describes."""
        return cls(robot, host=config.host, port=config.port)

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        """What to type in Foxglove's "Open connection" dialog."""
        host = "127.0.0.1" if self._host in ("0.0.0.0", "::", "") else self._host
        return f"ws://{host}:{self.port}"

    def has_subscriber(self, topic: str) -> bool:
        """True once a client's subscription to ``topic`` has reached the server."""
        return self._channels[topic].has_sinks()

    def publish(self, outputs: Iterable[FoxgloveOutput], time_s: float) -> None:
        """Queue ``outputs`` for the clients, stamped ``time_s`` (never blocks)."""
        log_time_ns = max(0, int(time_s * 1e9))
        for output in outputs:
            if output.latch_key is not None or output.unlatch:
                with self._lock:
                    kept = self._latched.setdefault(output.topic, {})
                    for gone in output.unlatch:
                        kept.pop(gone, None)
                    if output.latch_key is not None:
                        kept[output.latch_key] = (output.data, log_time_ns)
            self._channels[output.topic].log(output.data, log_time=log_time_ns)
            self.published += 1

    def _resend(self, topic: str) -> None:
        with self._lock:
            latched = list(self._latched.get(topic, {}).values())
        for data, log_time_ns in latched:
            self._channels[topic].log(data, log_time=log_time_ns)

    def close(self) -> None:
        """Stop serving (idempotent)."""
        self._server.stop()


class _Resender(ServerListener):
    """The SDK's server listener: a client's subscribe gets the latched message at once.
    Subclassing the SDK's protocol gives the other callbacks its no-op defaults (the SDK
    calls each of them; a missing one fails on every unsubscribe)."""

    def __init__(self, server: FoxgloveServer) -> None:
        self._server = server

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self._server._resend(channel.topic)


class FoxgloveFeed:
    """Messages through a scene to a server, each stamped with its own time (the latest
    such time for a message without one); :meth:`attach` feeds it a daemon's own bus."""

    def __init__(self, server: FoxgloveServer, scene: FoxgloveScene) -> None:
        self._server = server
        self._scene = scene
        self._time_s = 0.0
        self.received = 0
        self._subscriptions: list[Subscription] = []

    def attach(self, bus: Bus) -> None:
        """Everything the daemon on ``bus`` publishes, in process (as the recorder sees it)."""
        self._subscriptions += [
            bus.subscribe(cls, self.on_message, remote=False)
            for cls in topics.TOPICS.values()
            if cls.origin == "daemon"
        ]

    def on_message(self, message: msg.Message) -> None:
        self.received += 1
        own = msg.message_time_s(message)
        if own is not None:
            self._time_s = max(self._time_s, own)
        self._server.publish(self._scene.translate(message, self._time_s), self._time_s)

    def on_bus_message(self, topic: str, message: msg.Message | bytes) -> None:
        """The callback of :meth:`scheduler.runtime.bus.Bus.subscribe_everything` (a bridge's)."""
        if not isinstance(message, bytes):  # weights and learner blobs: nothing to draw
            self.on_message(message)

    def close(self) -> None:
        for subscription in self._subscriptions:
            subscription.close()
        self._subscriptions.clear()


async def run_bridge(
    bus_config: BusConfig, robot: str, config: FoxgloveConfig, *, out: TextIO
) -> int:
    """``rfqd-rt foxglove``: serve ``robot``'s bus to Foxglove until SIGINT or SIGTERM.

    Raises:
        FoxgloveServerError: the server's address cannot be bound.
    """
    loop = asyncio.get_running_loop()
    done = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, done.set)
    server = FoxgloveServer.start(robot, config)
    try:
        with open_zenoh(bus_config) as session:
            bus = Bus(robot, session=session, loop=loop)
            feed = FoxgloveFeed(server, scene_for(robot, config))
            subscription = bus.subscribe_everything(feed.on_bus_message)
            print(
                f"foxglove: serving robot {robot} (bus {', '.join(bus_config.connect)}) on "
                f"{server.url}; in Foxglove: Open connection -> Foxglove WebSocket",
                file=out, flush=True,
            )  # fmt: skip
            try:
                await done.wait()
            finally:
                subscription.close()
                bus.close()
            print(f"foxglove: {feed.received} messages in, {server.published} out", file=out)
    finally:
        server.close()
        for signum in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError):
                loop.remove_signal_handler(signum)
    return 0
