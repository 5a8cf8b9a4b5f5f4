"""scheduler.runtime.bus: in-process delivery, zenoh between sessions, hostile payloads."""

from __future__ import annotations

import asyncio
import json
import time

import pytest
import zenoh

from rfqd_rt import messages as msg
from rfqd_rt.config import BusConfig
from scheduler.protocol import topics
from scheduler.runtime.bus import Bus, BusError, open_zenoh
from tests.helpers import free_tcp_endpoint

# A safety bound on waiting for zenoh's threads, not a timing under test.
DELIVERY_TIMEOUT_S = 10.0


def test_in_process_subscribers_are_called_in_publish_order() -> None:
    bus = Bus("q")
    seen: list[str] = []
    bus.subscribe(msg.ControlMessage, lambda m: seen.append(m.command))
    subscription = bus.subscribe(msg.ControlMessage, lambda m: seen.append("second " + m.command))
    bus.publish(msg.ControlMessage(command="pause"))
    subscription.close()
    subscription.close()  # idempotent
    bus.publish(msg.ControlMessage(command="resume"))
    assert seen == ["pause", "second pause", "resume"]
    assert bus.published == 2


def test_messages_reject_unknown_fields_and_non_finite_numbers() -> None:
    with pytest.raises(ValueError, match="extra"):
        msg.ControlMessage.model_validate_json('{"command": "pause", "force": true}')
    with pytest.raises(ValueError, match="command"):
        msg.ControlMessage.model_validate_json('{"command": "explode"}')
    with pytest.raises(ValueError, match="finite"):
        msg.PoseMessage(x_m=float("nan"), y_m=0.0, yaw_rad=0.0)


def test_every_topic_has_a_json_schema() -> None:
    for topic, message_type in topics.TOPICS.items():
        schema = json.loads(msg.json_schema(message_type))
        assert schema["type"] == "object", topic
        assert schema["additionalProperties"] is False, topic


def pair(endpoint: str) -> tuple[BusConfig, BusConfig]:
    return BusConfig(listen=(endpoint,)), BusConfig(listen=(), connect=(endpoint,))


async def until(condition, what: str) -> None:
    """Poll ``condition`` (set by zenoh's threads via the loop) within the safety bound."""
    try:
        async with asyncio.timeout(DELIVERY_TIMEOUT_S):
            while not condition():  # noqa: ASYNC110 (the condition is not an event of ours)
                await asyncio.sleep(0.005)
    except TimeoutError:
        pytest.fail(f"never received {what}")


def test_remote_messages_cross_sessions_and_malformed_ones_are_counted() -> None:
    endpoint = free_tcp_endpoint()
    daemon_config, client_config = pair(endpoint)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        with open_zenoh(daemon_config) as a, open_zenoh(client_config) as b:
            daemon = Bus("q", session=a, loop=loop)
            client = Bus("q", session=b, loop=loop)
            commands: list[str] = []
            own: list[str] = []
            daemon.subscribe(msg.ControlMessage, lambda m: commands.append(m.command))
            client.subscribe(msg.StatusMessage, lambda m: own.append(m.mode), local=False)
            everything: list[tuple[str, object]] = []
            client.subscribe_everything(lambda topic, m: everything.append((topic, m)))
            await until(lambda: client.has_subscriber("control"), "the daemon's /control")
            # Hostile or broken payloads straight onto the daemon's key...
            b.put("rfqd/q/control", b"not json")
            b.put("rfqd/q/control", b'{"command": "explode"}')
            b.put("rfqd/q/control", b'{"command": "pause", "extra": 1}')
            # ... then a good one (which may overtake them: it goes at a higher priority).
            client.publish(msg.ControlMessage(command="stop"))
            await until(lambda: commands and daemon.dropped == 3, "all four")
            assert commands == ["stop"]
            assert daemon.dropped == 3
            # The daemon's own publication reaches its in-process subscriber once, not
            # twice (zenoh does not echo it back), and reaches the client.
            daemon.publish(msg.ControlMessage(command="resume"))
            assert commands == ["stop", "resume"]
            status = msg.StatusMessage(
                time_s=1.0, heartbeat=1, mode="explore", evaluations=3, preempted=0,
                uptime_s=1.0, model_version=0, dropped_messages=3,
            )  # fmt: skip
            daemon.publish(status)
            daemon.publish_bytes(topics.WEIGHTS_TOPIC, b"\x00\x01")
            a.put("rfqd/q/nonsense", b"{}")

            # Wait for what is asserted: a count of 2 was met by the earlier /control and the
            # status, before the weights (seen failing under load).
            def seen_topics() -> set[str]:
                return {topic for topic, _ in everything}

            await until(lambda: own and {"status", "model/weights"} <= seen_topics(), "the status")
            await asyncio.sleep(0)
            assert own == ["explore"]
            assert ("status", status) in everything
            assert ("model/weights", b"\x00\x01") in everything
            await until(lambda: client.dropped >= 1, "the unknown topic")
            assert client.dropped == 1  # rfqd/q/nonsense: no such topic
            daemon.close()
            client.close()

    asyncio.run(main())


def test_a_busy_port_is_a_one_line_error() -> None:
    endpoint = free_tcp_endpoint()
    with open_zenoh(BusConfig(listen=(endpoint,))), pytest.raises(BusError) as error:
        open_zenoh(BusConfig(listen=(endpoint,))).__enter__()
    text = str(error.value)
    assert "\n" not in text
    assert f"listen=['{endpoint}']" in text
    assert "Address already in use" in text
    assert "bus.listen" in text
    assert "another daemon on that port" in text


def test_a_client_that_finds_no_one_is_told_to_check_the_endpoint() -> None:
    endpoint = free_tcp_endpoint()  # nobody listens there
    config = BusConfig(mode="client", listen=(), connect=(endpoint,))
    with pytest.raises(BusError) as error:
        open_zenoh(config).__enter__()
    text = str(error.value)
    assert "\n" not in text
    assert f"connect=['{endpoint}']" in text
    assert "is a daemon or router up at that endpoint? set bus.connect" in text
    assert "another daemon on that port" not in text  # no port was taken


def test_sessions_are_closed_on_error() -> None:
    endpoint = free_tcp_endpoint()
    opened = []

    def fail_inside() -> None:
        with open_zenoh(BusConfig(listen=(endpoint,))) as session:
            opened.append(session)
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        fail_inside()
    assert opened[0].is_closed()
    # The port is free again.
    with open_zenoh(BusConfig(listen=(endpoint,))):
        pass


def test_zenoh_config_has_no_scouting() -> None:
    from scheduler.runtime.bus import zenoh_config

    config = zenoh_config(BusConfig())
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert isinstance(config, zenoh.Config)


def test_too_big_a_message_and_a_flood_are_dropped_unread_and_counted() -> None:
    endpoint = free_tcp_endpoint()
    daemon_config, client_config = pair(endpoint)
    limits = BusConfig(max_message_bytes=10_000, max_backlog_bytes=1_000_000)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        with open_zenoh(daemon_config) as a, open_zenoh(client_config) as b:
            daemon = Bus("q", session=a, loop=loop, limits=limits)
            client = Bus("q", session=b, loop=loop)
            commands: list[str] = []
            blobs: list[int] = []
            daemon.subscribe(msg.ControlMessage, lambda m: commands.append(m.sender))
            daemon.subscribe_bytes("learner/sync", lambda p: blobs.append(len(p)), local=False)
            await until(lambda: client.has_subscriber("control"), "the daemon's /control")
            # Both subscriptions known on the client's side, or zenoh drops a put it has no
            # route for (1 run in 12 lost the blob so).
            await until(lambda: client.has_subscriber("learner/sync"), "the daemon's /sync")
            client.publish(msg.ControlMessage(command="pause", sender="x" * 20_000))  # too big
            client.publish_bytes("learner/sync", b"\x00" * 20_000)  # binary: no size limit
            await until(lambda: daemon.dropped == 1 and blobs, "the big ones")
            assert commands == []
            # A flood arrives while the loop is busy (this test holds it): beyond 1 MB
            # waiting, the rest is dropped, not queued.
            before_received, before_dropped = daemon.received_remote, daemon.dropped
            for _ in range(60):
                client.publish_bytes("learner/sync", b"\x01" * 50_000)
            deadline = time.monotonic() + DELIVERY_TIMEOUT_S
            while daemon.received_remote < before_received + 60 and time.monotonic() < deadline:
                time.sleep(0.01)  # noqa: ASYNC251 (the loop blocked on purpose: zenoh receives)
            received = daemon.received_remote - before_received
            await until(lambda: len(blobs) - 1 + daemon.dropped - before_dropped >= received,
                        "every payload handled or dropped")  # fmt: skip
            kept = len(blobs) - 1
            assert kept <= 20  # at most 1 MB of it waited for the loop
            assert daemon.dropped - before_dropped == received - kept
            assert received - kept >= min(received, 40) - 20  # the rest was dropped

    asyncio.run(main())


def test_has_subscriber_means_another_session_not_this_one() -> None:
    endpoint = free_tcp_endpoint()
    daemon_config, client_config = pair(endpoint)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        with open_zenoh(client_config) as b:
            client = Bus("q", session=b, loop=loop)
            # A monitor's own wildcard subscription is no daemon to send a command to.
            client.subscribe_everything(lambda topic, m: None)
            client.subscribe(msg.ControlMessage, lambda m: None)
            assert not client.has_subscriber("control")
            with open_zenoh(daemon_config) as a:
                daemon = Bus("q", session=a, loop=loop)
                daemon.subscribe(msg.ControlMessage, lambda m: None)
                await until(lambda: client.has_subscriber("control"), "the daemon's /control")
                daemon.close()
            client.close()

    asyncio.run(main())
