"""``rfqd-rt monitor`` and the operator commands: other processes on the daemon's bus.

The monitor subscribes to ``rfqd/<robot>/**`` and either keeps a live view
(:class:`MonitorView`, redrawn once a second) or prints every message as a JSON line
(``--json``: ``{"key": ..., "topic": ..., "message": {...}}``; binary payloads as their size).
``pause``, ``resume`` and ``stop`` publish one :class:`~rfqd_rt.messages.ControlMessage`
once a daemon is seen subscribing to ``/control``, and fail with a clear line if none is.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import math
import signal
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, TextIO

from rfqd_rt import messages as msg
from rfqd_rt.config import BusConfig
from scheduler.protocol import learner as proto
from scheduler.protocol import topics
from scheduler.runtime.bus import Bus, open_zenoh, robot_key

if TYPE_CHECKING:
    import zenoh

__all__ = [
    "FleetView",
    "MonitorView",
    "client_bus_config",
    "list_robots",
    "monitor",
    "monitor_all",
    "send_command",
]

# How long a one-shot command waits for a daemon to be seen on /control (s, wall clock).
_COMMAND_WAIT_S = 3.0


def client_bus_config(bus: BusConfig, connect: Sequence[str]) -> BusConfig:
    """The bus settings of a client process: listen nowhere, connect to ``connect``
    (default: where the daemon listens, per the same config)."""
    endpoints = tuple(connect) or bus.connect or bus.listen
    return dataclasses.replace(bus, listen=(), connect=endpoints)


class MonitorView:
    """The latest of everything a daemon publishes, rendered as a few lines of text."""

    def __init__(self, robot: str, endpoints: Sequence[str]) -> None:
        self.robot = robot
        self.endpoints = tuple(endpoints)
        self.status: msg.StatusMessage | None = None
        self.archive: msg.ArchiveMessage | None = None
        self.model: msg.ModelMessage | None = None
        self.state: msg.StateMessage | None = None
        self.episode: msg.EpisodeMessage | None = None
        self.learner: proto.LearnerStatusMessage | None = None
        self.learner_wall_s: float | None = None
        self.safety: collections.deque[msg.SafetyMessage] = collections.deque(maxlen=5)
        self.received = 0
        self.last_received_wall_s: float | None = None

    def update(self, topic: str, message: msg.Message | bytes) -> None:
        self.received += 1
        self.last_received_wall_s = time.monotonic()
        if isinstance(message, msg.StatusMessage):
            self.status = message
        elif isinstance(message, msg.ArchiveMessage):
            self.archive = message
        elif isinstance(message, msg.ModelMessage):
            self.model = message
        elif isinstance(message, msg.StateMessage):
            self.state = message
        elif isinstance(message, msg.EpisodeMessage):
            self.episode = message
        elif isinstance(message, msg.SafetyMessage):
            self.safety.append(message)
        elif isinstance(message, proto.LearnerStatusMessage):
            self.learner, self.learner_wall_s = message, time.monotonic()

    def render(self, *, dropped: int = 0) -> str:
        """The view as text (no terminal control codes)."""
        lines = [f"rfqd-rt monitor: robot {self.robot} at {', '.join(self.endpoints)}"]
        if self.received == 0:
            lines.append("waiting for the daemon (nothing received yet)")
            return "\n".join(lines)
        s = self.status
        if s is not None:
            per_hour = 3600.0 * s.evaluations / s.uptime_s if s.uptime_s > 0 else math.nan
            lines.append(
                f"mode {s.mode:8s} evaluations {s.evaluations} ({s.preempted} preempted)  "
                f"{per_hour:.0f} per hour  uptime {_hms(s.uptime_s)}  heartbeat {s.heartbeat}"
            )
        a = self.archive
        if a is not None:
            best = f"{a.max_fitness:+.3f}" if a.max_fitness is not None else "-"
            lines.append(
                f"archive {a.size} elites  coverage {100 * a.coverage:.1f}%  "
                f"QD score {a.qd_score:.1f}  max fitness {best}"
            )
        m = self.model
        if m is not None:
            lines.append(
                f"model v{m.version}  holdout NLL {m.holdout_nll:+.3f}  MSE {m.holdout_mse:.3f}  "
                f"({m.transitions} transitions, {m.duration_s:.1f} s)"
            )
        else:
            lines.append("model: none yet")
        if s is not None and s.learner != "none":
            line = f"learner {s.learner} ({s.learner_activity})"
            node = self.learner
            if node is not None and self.learner_wall_s is not None:
                age = time.monotonic() - self.learner_wall_s
                line += (
                    f"  node {node.learner}: {node.activity}, model v{node.model_version}, "
                    f"{node.buffer_rows} transitions, {node.candidates} imagined, "
                    f"{node.jobs} jobs, heard {age:.0f} s ago"
                )
            lines.append(line)
        st = self.state
        if st is not None:
            lines.append(
                f"pose ({st.pose.x_m:+.3f}, {st.pose.y_m:+.3f}) m  yaw {st.pose.yaw_rad:+.2f} rad  "
                f"{st.distance_from_centre_m:.3f} m from centre  tilt {st.tilt_rad:.2f} rad"
            )
        e = self.episode
        if e is not None:
            lines.append(
                f"last execution #{e.index + 1}: {e.mode} ({e.reason}) {e.outcome}, "
                f"descriptor ({e.descriptor_m[0]:+.3f}, {e.descriptor_m[1]:+.3f}) m, "
                f"fitness {e.fitness:+.3f}, {e.verdict}"
            )
        for event in self.safety:
            lines.append(f"safety t={event.time_s:.1f} s {event.event}: {event.cause}")
        daemon_dropped = s.dropped_messages if s is not None else 0
        lines.append(f"dropped messages: daemon {daemon_dropped}, monitor {dropped}")
        return "\n".join(lines)


def _hms(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


async def monitor(
    bus_config: BusConfig, robot: str, *, json_lines: bool, out: TextIO, refresh_s: float = 1.0
) -> int:
    """Show (or print) what ``robot``'s daemon publishes until SIGINT or SIGTERM."""
    loop = asyncio.get_running_loop()
    done = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, done.set)
    view = MonitorView(robot, bus_config.connect)
    live = out.isatty() and not json_lines
    try:
        with open_zenoh(bus_config) as session:
            bus = Bus(robot, session=session, loop=loop)

            def on_message(topic: str, message: msg.Message | bytes) -> None:
                if json_lines:
                    out.write(msg.json_line(robot_key(robot, topic), topic, message) + "\n")
                    out.flush()
                view.update(topic, message)

            subscription = bus.subscribe_everything(on_message)
            try:
                while not done.is_set():
                    if not json_lines:
                        text = view.render(dropped=bus.dropped)
                        out.write(("\x1b[H\x1b[J" + text + "\n") if live else text + "\n\n")
                        out.flush()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(done.wait(), refresh_s)
            finally:
                subscription.close()
                bus.close()
    finally:
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(signum)
    return 0


def list_robots(bus_config: BusConfig, *, wait_s: float = 1.0) -> list[str]:
    """The robots whose daemons are on the bus now (their liveliness tokens), by name."""
    with open_zenoh(bus_config) as session:
        replies = session.liveliness().get(
            robot_key("*", topics.DAEMON_PRESENCE_TOPIC), timeout=wait_s
        )
        return sorted({str(r.ok.key_expr).split("/")[1] for r in replies if r.ok is not None})


class FleetView:
    """One line per robot on the bus: its latest ``/status`` and ``/archive``; and one per
    fleet (``rfqd-rt fleet``, a fleet learner): its shared archive's ``fleet/archive``."""

    def __init__(self, endpoints: Sequence[str]) -> None:
        self.endpoints = tuple(endpoints)
        self.status: dict[str, msg.StatusMessage] = {}
        self.archive: dict[str, msg.ArchiveMessage] = {}
        self.shared: dict[str, proto.FleetArchiveMessage] = {}  # by fleet name
        self.dropped = 0

    TOPICS = ("status", "archive", proto.FleetArchiveMessage.topic)

    def update(self, key: str, payload: bytes) -> None:
        robot, topic = key.split("/")[1], key.split("/", 2)[2]
        tables: dict[str, tuple[type[msg.Message], dict]] = {
            "status": (msg.StatusMessage, self.status),
            "archive": (msg.ArchiveMessage, self.archive),
            proto.FleetArchiveMessage.topic: (proto.FleetArchiveMessage, self.shared),
        }
        if topic not in tables:
            return
        cls, table = tables[topic]
        try:
            table[robot] = cls.model_validate_json(payload)
        except ValueError:
            self.dropped += 1

    def render(self) -> str:
        lines = [f"rfqd-rt monitor --all: {len(self.status)} robots at {', '.join(self.endpoints)}"]
        for robot in sorted(set(self.status) | set(self.archive)):
            s, a = self.status.get(robot), self.archive.get(robot)
            line = f"{robot:16s}"
            if s is not None:
                line += f" {s.mode:9s} {s.evaluations:5d} evaluations  uptime {_hms(s.uptime_s)}"
            if a is not None:
                line += f"  archive {a.size}  coverage {100 * a.coverage:.1f}%  QD {a.qd_score:.1f}"
            lines.append(line)
        for fleet, m in sorted(self.shared.items()):
            lines.append(
                f"{fleet:16s} shared archive of {len(m.robots)} robots: {m.evaluations} "
                f"evaluations  archive {m.size}  coverage {100 * m.coverage:.1f}%  "
                f"QD {m.qd_score:.1f}"
            )
        if len(lines) == 1:
            lines.append("waiting for daemons (nothing received yet)")
        return "\n".join(lines)


@contextlib.contextmanager
def following_every_robot(
    session: zenoh.Session, on_sample: Callable[[str, bytes], None]
) -> Iterator[None]:
    """While open, every robot's ``status`` and ``archive`` and every fleet's
    ``fleet/archive`` go to ``on_sample(key, payload)`` on the running loop (what a
    :class:`FleetView` reads)."""
    loop = asyncio.get_running_loop()
    subscribers = [
        session.declare_subscriber(
            robot_key("*", topic),
            lambda sample: loop.call_soon_threadsafe(
                on_sample, str(sample.key_expr), sample.payload.to_bytes()
            ),
        )
        for topic in FleetView.TOPICS
    ]
    try:
        yield
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()


async def monitor_all(bus_config: BusConfig, *, out: TextIO, refresh_s: float = 1.0) -> int:
    """One line per robot on the bus, redrawn until SIGINT or SIGTERM."""
    loop = asyncio.get_running_loop()
    done = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, done.set)
    view = FleetView(bus_config.connect)
    live = out.isatty()
    try:
        with open_zenoh(bus_config) as session, following_every_robot(session, view.update):
            while not done.is_set():
                text = view.render()
                out.write(("\x1b[H\x1b[J" + text + "\n") if live else text + "\n\n")
                out.flush()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(done.wait(), refresh_s)
    finally:
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(signum)
    return 0


def send_command(bus_config: BusConfig, robot: str, command: str) -> None:
    """Publish one operator command to ``robot``'s daemon; raises ``LookupError`` naming
    the endpoints when no daemon subscribes to its ``/control`` within a few seconds."""
    with open_zenoh(bus_config) as session:
        bus = Bus(robot, session=session)
        try:
            deadline = time.monotonic() + _COMMAND_WAIT_S
            while not bus.has_subscriber(msg.ControlMessage.topic):
                if time.monotonic() > deadline:
                    raise LookupError(
                        f"no rfqd-rt daemon for robot {robot!r} at "
                        f"{', '.join(bus_config.connect) or '(no endpoint)'}: is it running? "
                        "(--connect ENDPOINT, --name NAME)"
                    )
                time.sleep(0.02)
            bus.publish(msg.ControlMessage(command=command, sender=socket.gethostname()))
        finally:
            bus.close()
