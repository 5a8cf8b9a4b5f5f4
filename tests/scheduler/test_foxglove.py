"""The Foxglove view: Foxglove's own schemas, live over its WebSocket protocol and recorded.

The live tests are clients of the real server (``foxglove-sdk``) speaking the protocol with
``websockets``; every Foxglove message is decoded with the protobuf classes of
``foxglove-schemas-protobuf``, Foxglove's own, not with anything of ours.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import websockets
from foxglove.websocket import ServerListener
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from drivers.qutee_urdf import QuteeGeometry, qutee_urdf
from replay.mcap_file import is_view_key, read_recording
from replay.run_directory import RunDirectory
from rfqd_rt import messages as msg
from rfqd_rt.config import FoxgloveConfig, parse_config
from rfqd_rt.pose import quaternion_multiply
from scheduler.cli import main
from scheduler.foxglove.layout import SHIPPED_LAYOUT, layout_json
from scheduler.foxglove.live import FoxgloveServer, FoxgloveServerError
from scheduler.foxglove.scene import FoxgloveScene, foxglove_channels, urdf_joints
from scheduler.runtime.bus import open_zenoh
from scheduler.session import Session
from scheduler.simulated_run import run_simulated_session
from scheduler.tools.playback import load_for_replay, republish
from tests.helpers import free_tcp_endpoint, small_rfqd_config, wait_until

ROBOT = "qutee"
TF = f"rfqd/{ROBOT}/foxglove/tf"
SCHEMAS = {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log", "std_msgs/String"}


def _state(x: float, y: float, yaw: float, height: float = 0.1, t: float = 1.0):
    return msg.StateMessage(
        time_s=t, published_s=t, pose=msg.PoseMessage(x_m=x, y_m=y, yaw_rad=yaw),
        height_m=height, linear_velocity_m_s=(0, 0, 0), yaw_rate_rad_s=0, tilt_rad=0,
        distance_from_centre_m=math.hypot(x, y), position_std_m=0.001, frame="update",
    )  # fmt: skip


def _decode_tf(data: bytes) -> FrameTransforms:
    tf = FrameTransforms()
    tf.ParseFromString(data)
    return tf


# --- the scene: our messages in Foxglove's schemas ---------------------------------------------


def test_the_body_transform_is_the_state_pose_and_the_mocap_tilt() -> None:
    scene = FoxgloveScene(ROBOT, qutee_urdf())
    roll = 0.3  # a mocap frame rolled 0.3 rad about x, heading 2.0 rad in the mocap's world
    q_world = quaternion_multiply(_quat_z(2.0), (math.sin(roll / 2), 0.0, 0.0, math.cos(roll / 2)))
    scene.translate(
        msg.MocapMessage(capture_time_s=1, receive_time_s=1, position_m=(0, 0, 0.1),
                         quaternion_xyzw=q_world, valid=True), 1.0,
    )  # fmt: skip
    outputs = scene.translate(_state(0.12, -0.05, 0.5, height=0.09), 2.5)
    [tf_out] = [o for o in outputs if o.topic == TF]
    [body] = _decode_tf(tf_out.data).transforms
    assert (body.parent_frame_id, body.child_frame_id) == ("run", "base_link")
    t = body.translation
    assert (t.x, t.y, t.z) == pytest.approx((0.12, -0.05, 0.09))
    r = body.rotation
    # The run-frame heading (0.5) with the mocap's roll kept and its own heading dropped.
    expected = quaternion_multiply(_quat_z(0.5), (math.sin(roll / 2), 0.0, 0.0, math.cos(roll / 2)))
    assert (r.x, r.y, r.z, r.w) == pytest.approx(expected, abs=1e-9)
    assert body.timestamp.seconds == 2
    assert body.timestamp.nanos == pytest.approx(5e8, abs=2)


def test_joint_transforms_chain_the_urdf_to_each_foot() -> None:
    scene = FoxgloveScene(ROBOT, qutee_urdf())
    g = QuteeGeometry()
    angles = [0.0] * 12
    angles[0] = 0.4  # leg 1 shoulder
    angles[1] = 0.3  # leg 1 elbow
    joints = msg.JointsMessage(time_s=1.0, positions_rad=angles, velocities_rad_s=[0.0] * 12)
    [out] = [o for o in scene.translate(joints, 1.0) if o.topic == TF]
    transforms = {t.child_frame_id: t for t in _decode_tf(out.data).transforms}
    assert set(transforms) == {j.child for j in urdf_joints(qutee_urdf())}
    # leg 1's wrist (start of the foot link) in base_link: shoulder, then two links.
    point = (0.0, 0.0, 0.0)
    for link in ("leg1_foot", "leg1_middle", "leg1_upper"):
        point = _apply(transforms[link], point)
    heading = math.pi / 4 + 0.4
    reach = g.upper_link_m + g.middle_link_m * math.cos(0.3)
    expected = (
        g.shoulder_offset_m * math.cos(math.pi / 4) + reach * math.cos(heading),
        g.shoulder_offset_m * math.sin(math.pi / 4) + reach * math.sin(heading),
        -g.middle_link_m * math.sin(0.3),  # a positive elbow lowers the link
    )
    assert point == pytest.approx(expected, abs=1e-9)


def test_zones_trail_archive_and_safety_in_foxglove_schemas() -> None:
    scene = FoxgloveScene(ROBOT, qutee_urdf(), trail_executions=2)
    status = msg.StatusMessage(
        time_s=0, heartbeat=0, mode="explore", evaluations=0, preempted=0, uptime_s=0,
        model_version=0, dropped_messages=0, exploration_radius_m=0.5, recovery_radius_m=0.75,
    )  # fmt: skip
    [zones] = [o for o in scene.translate(status, 0.0) if o.topic.endswith("/zones")]
    update = SceneUpdate()
    update.ParseFromString(zones.data)
    radii = sorted(math.hypot(line.points[0].x, line.points[0].y)
                   for line in update.entities[0].lines)  # fmt: skip
    assert radii == pytest.approx([0.5, 0.75])
    assert scene.translate(status, 1.0) == []  # unchanged zones are not sent again

    path = [(0.01 * i, 0.0) for i in range(40)]
    for x, y in path:
        scene.translate(_state(x, y, 0.0), 1.0)
    episode = msg.EpisodeMessage(
        index=0, mode="recover", reason="home", outcome="completed", genotype=[0.5] * 24,
        start=msg.PoseMessage(x_m=0, y_m=0, yaw_rad=0),
        end=msg.PoseMessage(x_m=0.39, y_m=0, yaw_rad=0), descriptor_m=(0.39, 0.0), fitness=-0.1,
        verdict="added", start_s=0, end_s=3, missed_ticks=0, max_lateness_s=0, model_version=0,
    )  # fmt: skip
    outputs = {o.topic.rsplit("/", 1)[-1]: o for o in scene.translate(episode, 3.0)}
    trail = SceneUpdate()
    trail.ParseFromString(outputs["trail"].data)
    [line] = trail.entities[0].lines
    assert [c for p in line.points for c in (p.x, p.y)] == pytest.approx(
        [c for point in path for c in point]
    )
    assert (line.color.r, line.color.g) == pytest.approx((0.95, 0.55))  # recovering: orange
    log = Log()
    log.ParseFromString(outputs["log"].data)
    assert "recover" in log.message
    assert log.name == "rfqd-rt/episode"
    assert trail.entities[0].id == "trail/0"
    assert outputs["trail"].latch_key == "trail/0"
    # Past trail_executions (2) ended executions, the oldest is deleted, and unlatched.
    deleted = []
    for _ in range(3):
        for out in scene.translate(episode, 4.0):
            if out.topic.endswith("/trail") and out.unlatch:
                update = SceneUpdate()
                update.ParseFromString(out.data)
                deleted += [d.id for d in update.deletions]
                assert out.unlatch == tuple(d.id for d in update.deletions)
    assert deleted == ["trail/0", "trail/1"]

    elites = msg.ElitesMessage(
        evaluations=3, ids=[0, 1, 2], descriptors_m=[(0.1, 0.0), (0.0, 0.2), (-0.1, 0.0)],
        fitnesses=[-1.0, 0.0, -0.5],
    )  # fmt: skip
    [archive] = scene.translate(elites, 3.0)
    update = SceneUpdate()
    update.ParseFromString(archive.data)
    spheres = update.entities[0].spheres
    assert [c for s in spheres for c in (s.pose.position.x, s.pose.position.y)] == (
        pytest.approx([0.1, 0.0, 0.0, 0.2, -0.1, 0.0])
    )
    best, worst = spheres[1].color, spheres[0].color
    assert best.g > best.r
    assert worst.r > worst.g

    safety = msg.SafetyMessage(time_s=4, event="stop", cause="fell over")
    [out] = scene.translate(safety, 4.0)
    log.ParseFromString(out.data)
    assert log.level == Log.ERROR
    assert log.message == "stop: fell over"


# --- live: the WebSocket server -----------------------------------------------------------------


class _Client(threading.Thread):
    """A Foxglove WebSocket client on its own thread: reads the advertised channels,
    subscribes to ``topics`` and keeps every message it is sent."""

    def __init__(self, url: str, topics: set[str]) -> None:
        super().__init__(daemon=True)
        self.url, self.topics = url, topics
        self.channels: dict[str, dict] = {}
        self.received: list[tuple[str, int, bytes]] = []  # topic, log time (ns), payload
        self.subscribed = threading.Event()
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as err:  # reported by the test
            self.error = err
            self.subscribed.set()

    async def _main(self) -> None:
        async with websockets.connect(self.url, subprotocols=["foxglove.sdk.v1"]) as ws:
            by_id: dict[int, str] = {}
            while not self.topics <= set(self.channels):
                message = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(message, str) and json.loads(message)["op"] == "advertise":
                    for channel in json.loads(message)["channels"]:
                        self.channels[channel["topic"]] = channel
            subscriptions = []
            for i, topic in enumerate(sorted(self.topics)):
                subscriptions.append({"id": i, "channelId": self.channels[topic]["id"]})
                by_id[i] = topic
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
            self.subscribed.set()  # sent; the test waits for the server to have taken it
            while not self.stop.is_set():
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.1)
                except TimeoutError:
                    continue
                if isinstance(data, bytes) and data[0] == 0x01:  # message data
                    sub, log_time = struct.unpack_from("<IQ", data, 1)
                    self.received.append((by_id[sub], log_time, data[13:]))
            await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(by_id)}))


def _arrived(client: _Client, stamp_ns: int) -> bool:
    """Whether the body transform stamped ``stamp_ns`` (to the nanosecond a float keeps)
    has reached ``client``."""
    return any(abs(s - stamp_ns) < 2 for s in _body_translations(list(client.received)))


def _body_translations(received: list[tuple[str, int, bytes]]) -> dict[int, tuple]:
    out = {}
    for topic, _, data in received:
        if topic != TF:
            continue
        for t in _decode_tf(data).transforms:
            if t.child_frame_id == "base_link":
                stamp = t.timestamp.seconds * 1_000_000_000 + t.timestamp.nanos
                out[stamp] = (t.translation.x, t.translation.y, t.translation.z)
    return out


@pytest.mark.slow
def test_a_live_client_sees_the_robot_move_as_state_says(tmp_path: Path) -> None:
    server = FoxgloveServer.start(ROBOT, FoxgloveConfig(port=0))
    client = _Client(server.url, {TF, f"rfqd/{ROBOT}/foxglove/zones"})
    client.start()
    assert client.subscribed.wait(30)
    assert client.error is None, client.error
    wait_until(lambda: server.has_subscriber(TF), "the server taking the subscription", 30)
    schemas = {c["schemaName"] for c in client.channels.values()}
    assert schemas == SCHEMAS
    assert client.channels[TF]["encoding"] == "protobuf"
    states: list[msg.StateMessage] = []

    def capture(session: Session) -> None:
        session.bus.subscribe(msg.StateMessage, states.append, remote=False)

    config = small_rfqd_config("run.variant=random", "run.evaluations=2", "run.speed=5")
    try:
        run_simulated_session(config, foxglove=server, on_start=capture)
        last_s = states[-1].published_s
        # Messages reach the client in order: once the last state's is there, all are.
        wait_until(lambda: _arrived(client, round(last_s * 1e9)), "the last state", 60)
    finally:
        client.stop.set()
        client.join(30)
        server.close()
    assert client.error is None, client.error
    published = {round(s.published_s * 1e9): (s.pose.x_m, s.pose.y_m, s.height_m) for s in states}
    seen = _body_translations(client.received)
    assert len(seen) >= 0.9 * len(published) > 50
    for stamp, translation in seen.items():
        nearest = min(published, key=lambda p: abs(p - stamp))
        assert abs(nearest - stamp) < 2
        assert translation == pytest.approx(published[nearest], abs=1e-12)
    assert any(topic.endswith("/zones") for topic, _, _ in client.received)


def test_a_late_client_gets_the_latched_scene_and_may_leave() -> None:
    server = FoxgloveServer.start(ROBOT, FoxgloveConfig(port=0))
    scene = FoxgloveScene(ROBOT, qutee_urdf())
    status = msg.StatusMessage(
        time_s=5, heartbeat=0, mode="explore", evaluations=0, preempted=0, uptime_s=0,
        model_version=0, dropped_messages=0, exploration_radius_m=0.5, recovery_radius_m=0.75,
    )  # fmt: skip
    server.publish(scene.translate(status, 5.0), 5.0)  # before anyone is connected
    zones, description = f"rfqd/{ROBOT}/foxglove/zones", f"rfqd/{ROBOT}/foxglove/robot_description"
    client = _Client(server.url, {zones, description})
    client.start()
    try:
        assert client.subscribed.wait(30)
        wait_until(lambda: len({t for t, _, _ in client.received}) >= 2, "both latched", 30)
    finally:
        client.stop.set()
        client.join(30)  # leaving: the server calls its listener's on_unsubscribe
        wait_until(lambda: not server.has_subscriber(zones), "the client gone", 30)
        server.close()
    assert client.error is None, client.error
    got = {topic: (log_time, data) for topic, log_time, data in client.received}
    assert got[zones][0] == 5_000_000_000
    assert json.loads(got[description][1])["data"].startswith("<?xml")
    # The SDK calls every callback of its listener protocol (a missing one fails, late and
    # on its own thread, each time a client leaves): ours has them all.
    callbacks = [name for name in vars(ServerListener) if name.startswith("on_")]
    assert "on_unsubscribe" in callbacks
    assert all(callable(getattr(server.listener, name, None)) for name in callbacks)


def test_a_taken_port_is_one_line_and_the_run_creates_nothing(tmp_path: Path, capsys) -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        with pytest.raises(FoxgloveServerError, match=f"127.0.0.1:{port}") as caught:
            FoxgloveServer.start(ROBOT, FoxgloveConfig(port=port))
        assert "\n" not in str(caught.value)
        code = main([
            "run", "--set", "foxglove.enabled=true", "--set", f"foxglove.port={port}",
            "--set", f"recording.root='{tmp_path / 'runs'}'", "--evaluations", "1",
        ])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("rfqd-rt: error: foxglove: cannot serve on")
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "runs").exists()


# --- the recording -------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_recording_holds_foxglove_channels_that_follow_state(tmp_path: Path) -> None:
    directory = RunDirectory.at(tmp_path / "run")
    config = small_rfqd_config("run.variant=random", "run.evaluations=3")
    run_simulated_session(config, run_dir=directory)
    with directory.mcap_path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        views = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()
                 if is_view_key(c.topic)}  # fmt: skip
        states, transforms, trail = {}, {}, None
        for _, channel, message in reader.iter_messages():
            if channel.topic == f"rfqd/{ROBOT}/state":
                s = msg.StateMessage.model_validate_json(message.data)
                states[message.log_time] = (s.pose.x_m, s.pose.y_m, s.height_m)
            elif channel.topic == TF:
                for t in _decode_tf(message.data).transforms:
                    if t.child_frame_id == "base_link":
                        transforms[message.log_time] = (
                            t.translation.x,
                            t.translation.y,
                            t.translation.z,
                        )
            elif channel.topic.endswith("/foxglove/trail"):
                trail = SceneUpdate()
                trail.ParseFromString(message.data)
    assert {s.name for s in views.values()} == SCHEMAS
    assert views[TF].encoding == "protobuf"
    # The schema is the SDK's FileDescriptorSet: what Foxglove (or anyone) decodes with.
    assert views[TF].data == foxglove_channels(ROBOT)[TF].data
    assert transforms
    assert transforms == {t: states[t] for t in transforms}
    assert len(transforms) == len(states)  # one body transform per recorded state
    assert trail is not None
    recorded_xy = {(x, y) for x, y, _ in states.values()}
    points = [(p.x, p.y) for line in trail.entities[0].lines for p in line.points]
    assert len(points) > 10
    assert set(points) <= recorded_xy
    # Readers of the run's own messages do not see the views.
    assert not any(is_view_key(m.key) for m in read_recording(directory.mcap_path).messages)


@pytest.mark.slow
def test_the_bridge_shows_a_replayed_recording(tmp_path: Path) -> None:
    directory = RunDirectory.at(tmp_path / "run")
    run_simulated_session(
        small_rfqd_config("run.variant=random", "run.evaluations=2"), run_dir=directory
    )
    endpoint = free_tcp_endpoint()
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    _, messages = load_for_replay(directory.mcap_path)
    # The test is the daemon's side here: it listens where the bridge connects.
    daemon_side = parse_config("", [f'bus.listen=["{endpoint}"]']).bus
    with open_zenoh(daemon_side) as session:
        bridge = subprocess.Popen(
            [sys.executable, "-m", "scheduler.cli", "foxglove", "--port", str(port),
             "--connect", endpoint],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            line = bridge.stdout.readline()  # type: ignore[union-attr]
            assert "foxglove: serving robot qutee" in line, bridge.stderr.read()  # type: ignore[union-attr]
            client = _Client(f"ws://127.0.0.1:{port}", {TF})
            client.start()
            assert client.subscribed.wait(30)
            assert client.error is None, client.error
            states = [m for m in messages if m.key == f"rfqd/{ROBOT}/state"]
            first, last = (round(msg.StateMessage.model_validate_json(m.data).published_s * 1e9)
                           for m in (states[0], states[-1]))  # fmt: skip
            # The first state again and again until it comes through: the bridge's zenoh
            # subscription and the client's subscription have both been taken.
            for _ in range(600):
                session.put(states[0].key, states[0].data)
                if _arrived(client, first):
                    break
                time.sleep(0.05)
            republish(session, messages, speed=20.0)
            wait_until(lambda: _arrived(client, last), "the last state through the bridge", 60)
            client.stop.set()
            client.join(30)
        finally:
            bridge.terminate()
            out, _ = bridge.communicate(timeout=10)
    assert bridge.returncode == 0
    recorded = {}
    for m in messages:
        if m.key == f"rfqd/{ROBOT}/state":
            s = msg.StateMessage.model_validate_json(m.data)
            recorded[round(s.published_s * 1e9)] = (s.pose.x_m, s.pose.y_m, s.height_m)
    seen = _body_translations(client.received)
    assert len(seen) >= 0.9 * len(recorded) > 20
    for stamp, translation in seen.items():
        nearest = min(recorded, key=lambda p: abs(p - stamp))
        assert abs(nearest - stamp) < 2
        assert translation == pytest.approx(recorded[nearest])
    assert "messages in" in out


# --- the layout ----------------------------------------------------------------------------------


def test_the_shipped_layout_is_the_built_one_and_names_our_channels(tmp_path: Path) -> None:
    assert SHIPPED_LAYOUT.read_text(encoding="utf-8") == layout_json(ROBOT)
    layout = json.loads(layout_json("arena-2"))
    text = json.dumps(layout)
    for needed in ("ThreeDee", "Plot", "Log", "RawMessages", "foxglove.Urdf",
                   "rfqd/arena-2/foxglove/robot_description", "rfqd/arena-2/foxglove/log",
                   "qd_score", "coverage", "max_lateness_s"):  # fmt: skip
        assert needed in text
    out = tmp_path / "layout.json"
    assert main(["foxglove", "--name", "arena-2", "--layout", str(out)]) == 0
    assert json.loads(out.read_text()) == layout


# --- helpers -------------------------------------------------------------------------------------


def _quat_z(angle: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def _apply(transform, point):  # type: ignore[no-untyped-def]
    """``point`` (child frame) in the parent frame of a decoded FrameTransform."""
    r = transform.rotation
    q = (r.x, r.y, r.z, r.w)
    p = quaternion_multiply(quaternion_multiply(q, (*point, 0.0)), (-q[0], -q[1], -q[2], q[3]))
    t = transform.translation
    return (p[0] + t.x, p[1] + t.y, p[2] + t.z)
