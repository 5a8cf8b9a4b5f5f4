"""The typed bus: messages of :mod:`rfqd_rt.messages` over eclipse-zenoh.

Two kinds of subscriber, one publish call:

- *in-process* subscribers (the daemon's own tasks) are called directly, on the event loop,
  in publish order. That keeps a simulated run deterministic and lets the watchdog see a
  state the moment the estimator publishes it, rather than after a round trip through
  zenoh's threads;
- *remote* subscribers (the daemon's ``/control``, a monitor, a recorder in another process)
  receive what other zenoh sessions publish. zenoh calls back on its own threads; the
  callback only copies the payload and hands it to the loop with ``call_soon_threadsafe``,
  where it is decoded. A payload that fails to decode or validate is dropped and counted
  in :attr:`Bus.dropped` (reported on ``/status``), never raised into a task. So is one
  that is not even read: a JSON message above ``bus.max_message_bytes``, or anything
  while ``bus.max_backlog_bytes`` of payloads already wait for the loop (a flood fills no
  memory; what is dropped then may be real, and the learner's watchdog resyncs).

A :class:`Bus` without a zenoh session is in-process only (tests, benches). Sessions are
opened by :func:`open_zenoh`, a context manager that always closes them: an unclosed
session keeps the process alive at exit. zenoh cannot be used in a forked child; any
worker process that opens a session must be started with the ``spawn`` method.
"""

# Long module: typed pub/sub: in-process delivery, zenoh, and the bounds on what arrives.

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import pydantic
import zenoh

from rfqd_rt.config import BusConfig, RouterConfig
from rfqd_rt.messages import Message
from scheduler.protocol.topics import STREAM_TOPICS, TOPICS
from scheduler.runtime.errors import BusError  # defined apart so the CLI imports no zenoh

__all__ = ["Bus", "BusError", "Subscription", "open_zenoh", "robot_key", "with_concrete_ports"]

M = TypeVar("M", bound=Message)

_JSON = zenoh.Encoding.APPLICATION_JSON
_BINARY = zenoh.Encoding.APPLICATION_OCTET_STREAM


def robot_key(robot: str, topic: str = "**") -> str:
    """The zenoh key expression of ``topic`` for ``robot``: ``rfqd/<robot>/<topic>``."""
    return f"rfqd/{robot}/{topic}"


def with_concrete_ports(config: BusConfig) -> BusConfig:
    """``config`` with every ``tcp/<host>:0`` listen endpoint given a free port now: the
    processes a daemon starts (its learner) must know where to find it."""
    import dataclasses
    import re
    import socket

    def concrete(endpoint: str) -> str:
        match = re.fullmatch(r"tcp/(.+):0", endpoint)
        if match is None:
            return endpoint
        host = match.group(1).strip("[]")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family) as probe:
            probe.bind((host, 0))
            port = probe.getsockname()[1]
        return f"tcp/{match.group(1)}:{port}"

    return dataclasses.replace(config, listen=tuple(concrete(e) for e in config.listen))


def zenoh_config(config: BusConfig) -> zenoh.Config:
    """The zenoh session configuration of ``[bus]``: no scouting beyond what is asked."""
    z = zenoh.Config()
    z.insert_json5("mode", json.dumps(config.mode))
    z.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
    z.insert_json5("connect/endpoints", json.dumps(list(config.connect)))
    z.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
    # Gossip would tell peers about each other's (possibly non-loopback) locators.
    z.insert_json5("scouting/gossip/enabled", "false")
    # A monitor started before its daemon finds it within a quarter of a second.
    z.insert_json5(
        "connect/retry", "{period_init_ms: 100, period_max_ms: 250, period_increase_factor: 1.5}"
    )
    _insert_tls(z, config, listens=bool(config.listen), connects=bool(config.connect))
    return z


def _insert_tls(z: zenoh.Config, config: BusConfig, *, listens: bool, connects: bool) -> None:
    """zenoh's own TLS transport (``transport/link/tls``) from ``[bus]``'s ``tls_*`` keys:
    this process's certificate on both the side it listens on and the side it connects
    from, the CA everyone's chains to, and mutual authentication."""
    if not config.tls_root_ca_certificate:
        return
    tls: dict[str, object] = {
        "root_ca_certificate": config.tls_root_ca_certificate,
        "enable_mtls": config.tls_mutual,
    }
    if config.tls_certificate:
        if listens:
            tls["listen_certificate"] = config.tls_certificate
            tls["listen_private_key"] = config.tls_private_key
        if connects:
            tls["connect_certificate"] = config.tls_certificate
            tls["connect_private_key"] = config.tls_private_key
    for path in (config.tls_root_ca_certificate, config.tls_certificate, config.tls_private_key):
        if path and not Path(path).is_file():
            raise BusError(f"bus: TLS file {path} does not exist (bus.tls_* keys)")
    z.insert_json5("transport/link/tls", json.dumps(tls))


def router_zenoh_config(bus: BusConfig, router: RouterConfig) -> zenoh.Config:
    """zenoh's router mode on ``router.listen``, with ``[bus]``'s TLS and, if given, the
    access control file (zenoh's own ``access_control`` object, JSON5)."""
    z = zenoh.Config()
    z.insert_json5("mode", '"router"')
    z.insert_json5("listen/endpoints", json.dumps(list(router.listen)))
    z.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast_scouting))
    z.insert_json5("scouting/gossip/enabled", "false")
    _insert_tls(z, bus, listens=True, connects=False)
    if router.access_control:
        try:
            text = Path(router.access_control).read_text(encoding="utf-8")
        except OSError as err:
            raise BusError(
                f"router: cannot read router.access_control {router.access_control}: {err.strerror}"
            ) from None
        try:
            z.insert_json5("access_control", text)
        except zenoh.ZError as err:
            raise BusError(
                f"router: {router.access_control} is not zenoh's access_control object: "
                f"{str(err).split(' at /', 1)[0]}"
            ) from None
    return z


def _open_hint(error: str) -> str:
    """What to check for zenoh's refusal: a connect that found no one is not a taken port."""
    if "Unable to connect" in error:
        return "is a daemon or router up at that endpoint? set bus.connect"
    return "is another daemon on that port? set bus.listen / bus.connect"


@contextlib.contextmanager
def open_zenoh(config: BusConfig) -> Iterator[zenoh.Session]:
    """A zenoh session for ``[bus]``, closed on exit whatever happens."""
    try:
        session = zenoh.open(zenoh_config(config))
    except zenoh.ZError as error:
        first = str(error).split(" at /", 1)[0]
        raise BusError(
            f"bus: cannot open zenoh with listen={list(config.listen)} "
            f"connect={list(config.connect)}: {first} ({_open_hint(first)})"
        ) from None
    try:
        yield session
    finally:
        session.close()


@dataclass(eq=False)
class Subscription:
    """One subscription; :meth:`close` stops it (idempotent)."""

    _closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self) -> None:
        while self._closers:
            self._closers.pop()()


class Bus:
    """Typed publish/subscribe for one robot's topics (module docstring)."""

    def __init__(
        self,
        robot: str,
        *,
        session: zenoh.Session | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        limits: BusConfig | None = None,
    ) -> None:
        limits = limits or BusConfig()
        self.robot = robot
        self._max_message_bytes = limits.max_message_bytes
        self._max_backlog_bytes = limits.max_backlog_bytes
        self._backlog_bytes = 0  # handed over by zenoh's threads, not yet handled by the loop
        self._backlog_lock = threading.Lock()
        self.received_remote = 0  # payloads zenoh delivered (counted on its threads)
        self._session = session
        self._loop = loop
        self._local: dict[str, list[Callable[[Any], None]]] = {}
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._remote_subscribers: list[zenoh.Subscriber] = []
        self.dropped = 0  # remote payloads that did not decode or validate
        self.published = 0

    @property
    def remote(self) -> bool:
        """True when messages also travel over zenoh."""
        return self._session is not None

    def key(self, topic: str) -> str:
        return robot_key(self.robot, topic)

    # -- publishing ----------------------------------------------------------------------------

    def publish(self, message: Message) -> None:
        """Deliver ``message`` to in-process subscribers now and to zenoh peers."""
        self.published += 1
        for callback in tuple(self._local.get(message.topic, ())):
            callback(message)
        if self._session is not None:
            self._publisher(message.topic).put(message.wire, encoding=_JSON)

    def publish_bytes(self, topic: str, payload: bytes, *, local: bool = True) -> None:
        """A binary payload (safetensors) on ``topic``; ``local=False`` sends it to other
        sessions only (safe from a helper thread, for payloads too big for the loop)."""
        self.published += 1
        if local:
            for callback in tuple(self._local.get(topic, ())):
                callback(payload)
        if self._session is not None:
            self._publisher(topic).put(payload, encoding=_BINARY)

    def prepare(self, topic: str) -> None:
        """Declare ``topic``'s publisher now (on the loop), so that a helper thread may
        publish on it later (:meth:`publish_bytes` with ``local=False``)."""
        if self._session is not None:
            self._publisher(topic)

    def _publisher(self, topic: str) -> zenoh.Publisher:
        publisher = self._publishers.get(topic)
        if publisher is None:
            assert self._session is not None
            # Streams may drop under congestion (a slow peer must not hold the control loop
            # back at 50 Hz); events block briefly rather than vanish, and go first.
            if topic in STREAM_TOPICS:
                congestion, priority = zenoh.CongestionControl.DROP, zenoh.Priority.DATA_LOW
            else:
                congestion, priority = zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA_HIGH
            # Remote destinations only: this session's own subscribers take remote origins
            # only (local delivery is in-process), and so has_subscriber means another
            # session: a session that also subscribes to rfqd/<robot>/** (a monitor, a
            # bridge) otherwise matched itself, and a one-shot message went out before the
            # route to the daemon existed (test_bus lost all four under load).
            publisher = self._session.declare_publisher(
                self.key(topic), congestion_control=congestion, priority=priority,
                allowed_destination=zenoh.Locality.REMOTE,
            )  # fmt: skip
            self._publishers[topic] = publisher
        return publisher

    def has_subscriber(self, topic: str) -> bool:
        """True when another zenoh session subscribes to ``topic`` (for one-shot senders)."""
        return self._session is not None and self._publisher(topic).matching_status.matching

    # -- subscribing ---------------------------------------------------------------------------

    def subscribe(
        self,
        message_type: type[M],
        callback: Callable[[M], None],
        *,
        local: bool = True,
        remote: bool = True,
    ) -> Subscription:
        """Call ``callback`` on the loop for every ``message_type`` published here (``local``)
        and by other zenoh sessions (``remote``)."""
        subscription = Subscription()
        topic = message_type.topic
        if local:
            subscription._closers.append(self._add_local(topic, callback))
        if remote and self._session is not None:

            def on_loop(payload: bytes) -> None:
                try:
                    message = message_type.model_validate_json(payload)
                except pydantic.ValidationError:
                    self.dropped += 1
                    return
                callback(message)

            subscription._closers.append(
                self._declare_remote(self.key(topic), lambda key, payload: on_loop(payload))
            )
        return subscription

    def subscribe_local_bytes(self, topic: str, callback: Callable[[bytes], None]) -> Subscription:
        """In-process subscriber to a binary topic (``model/weights``)."""
        return Subscription([self._add_local(topic, callback)])

    def subscribe_bytes(
        self, topic: str, callback: Callable[[bytes], None], *, local: bool = True
    ) -> Subscription:
        """Binary payloads on ``topic`` published here (``local``) and by other sessions."""
        subscription = Subscription()
        if local:
            subscription._closers.append(self._add_local(topic, callback))
        if self._session is not None:
            subscription._closers.append(
                self._declare_remote(
                    self.key(topic), lambda key, payload: callback(payload), json_topic=False
                )
            )
        return subscription

    # -- presence ------------------------------------------------------------------------------

    def declare_presence(self, topic: str) -> Subscription:
        """A zenoh liveliness token on ``topic``: other sessions see it appear now and vanish
        when this session closes or its host drops off the bus (zenoh's lease). Nothing
        without a zenoh session."""
        if self._session is None:
            return Subscription()
        token = self._session.liveliness().declare_token(self.key(topic))
        return Subscription([token.undeclare])

    def watch_presence(self, topic: str, callback: Callable[[str, bool], None]) -> Subscription:
        """``callback(key, alive)`` on the loop for every liveliness token under ``topic``
        that appears (including those already there) or vanishes."""
        if self._session is None:
            return Subscription()
        loop = self._loop or asyncio.get_running_loop()

        def on_sample(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            with contextlib.suppress(RuntimeError):  # the loop has closed
                loop.call_soon_threadsafe(callback, str(sample.key_expr), alive)

        subscriber = self._session.liveliness().declare_subscriber(
            self.key(f"{topic}/**"), on_sample, history=True
        )
        return Subscription([subscriber.undeclare])

    def _add_local(self, topic: str, callback: Callable[[Any], None]) -> Callable[[], None]:
        """Register an in-process callback; returns what removes it."""
        callbacks = self._local.setdefault(topic, [])
        callbacks.append(callback)
        return lambda: callbacks.remove(callback)

    def subscribe_everything(
        self, callback: Callable[[str, Message | bytes], None]
    ) -> Subscription:
        """Every message other sessions publish under ``rfqd/<robot>/``, decoded by topic:
        ``callback(topic, message)``; binary topics arrive as bytes. Unknown topics and bad
        payloads are counted in :attr:`dropped`."""
        if self._session is None:
            raise RuntimeError("subscribe_everything needs a zenoh session")
        prefix = self.key("")

        def on_loop(key: str, payload: bytes) -> None:
            topic = key.removeprefix(prefix)
            message_type = TOPICS.get(topic)
            if message_type is None:
                if topic.endswith("weights"):
                    callback(topic, payload)
                else:
                    self.dropped += 1
                return
            try:
                message = message_type.model_validate_json(payload)
            except pydantic.ValidationError:
                self.dropped += 1
                return
            callback(topic, message)

        return Subscription([self._declare_remote(self.key("**"), on_loop, json_topic=False)])

    def _count_dropped(self) -> None:
        self.dropped += 1

    def _declare_remote(
        self, key: str, on_loop: Callable[[str, bytes], None], *, json_topic: bool = True
    ) -> Callable[[], None]:
        """Subscribe to ``key`` from other sessions; returns what undeclares it. A JSON
        topic's payloads above ``bus.max_message_bytes`` are dropped unread."""
        assert self._session is not None
        loop = self._loop or asyncio.get_running_loop()

        def handle(key: str, payload: bytes) -> None:  # the loop
            with self._backlog_lock:
                self._backlog_bytes -= len(payload)
            on_loop(key, payload)

        def on_sample(sample: zenoh.Sample) -> None:
            # zenoh's thread: copy and hand over, nothing else (never block zenoh). Too big
            # a message, or too much already waiting (a flood), is dropped here, unread.
            payload = sample.payload.to_bytes()
            size = len(payload)
            with self._backlog_lock:
                self.received_remote += 1
                keep = self._backlog_bytes + size <= self._max_backlog_bytes and not (
                    json_topic and size > self._max_message_bytes
                )
                if keep:
                    self._backlog_bytes += size
            # RuntimeError: the loop has closed, the process is shutting down.
            with contextlib.suppress(RuntimeError):
                if keep:
                    loop.call_soon_threadsafe(handle, str(sample.key_expr), payload)
                else:
                    loop.call_soon_threadsafe(self._count_dropped)

        subscriber = self._session.declare_subscriber(
            key, on_sample, allowed_origin=zenoh.Locality.REMOTE
        )
        self._remote_subscribers.append(subscriber)

        def undeclare() -> None:
            if subscriber in self._remote_subscribers:
                self._remote_subscribers.remove(subscriber)
                subscriber.undeclare()

        return undeclare

    def close(self) -> None:
        """Undeclare every subscriber and publisher (the session is closed by its owner)."""
        for subscriber in self._remote_subscribers:
            subscriber.undeclare()
        self._remote_subscribers.clear()
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()
        self._local.clear()
