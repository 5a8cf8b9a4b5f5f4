"""Our bus messages as Foxglove's own schemas: what a 3D panel, a log panel and a plot need.

:class:`FoxgloveScene` turns the daemon's messages (``/state``, ``/mocap``, ``/joints``,
``/episode``, ``/archive/elites``, ``/candidates``, ``/safety``, ``/status``) into
encoded Foxglove messages on channels of their own (:func:`foxglove_channels`), for the
live WebSocket server (:mod:`scheduler.foxglove.live`) and for the recording
(:mod:`scheduler.recorder`). Our JSON channels stay what they are, the bus's truth; these
are a view of them, derived and nothing more.

Frames (``foxglove.FrameTransforms`` on ``<prefix>/tf``):

- ``run``: the root, the run frame (the robot's pose at the start of the run, heading +x),
  the frame ``/state``'s pose is in and the zones are centred on;
- ``base_link``: the body, translation ``(x_m, y_m, height_m)`` of ``/state``, rotation its
  yaw composed with the tilt (roll and pitch) of the latest valid ``/mocap`` frame;
- every URDF link: the parent link -> child link transform of each joint at the angle of
  ``/joints``, so the 3D panel's URDF layer (``<prefix>/robot_description``) moves.

Scene entities (``foxglove.SceneUpdate``), all in ``run``: ``zones`` (the exploration disc
and the recovery ring as circles, the run-frame origin as an arrow along +x), ``trail``
(the body's path over the last ``trail_executions`` executions, one entity ``trail/<k>``
per execution, blue when exploring, orange when recovering, grey while running),
``archive`` (each real elite at its descriptor, coloured by fitness from red, the worst, to
green, the best), ``candidates`` (the BSP's candidates' predicted descriptors, optional).
Episodes and safety events go to ``<prefix>/log`` as ``foxglove.Log``.
"""

# Long module: most of it is the keyword arguments of Foxglove's message constructors.

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import foxglove
import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from drivers.qutee_urdf import qutee_urdf
from replay.mcap_file import VIEW_SEGMENT
from rfqd_rt import messages as msg
from rfqd_rt.config import FoxgloveConfig
from rfqd_rt.pose import quaternion_about_axis as _about
from rfqd_rt.pose import quaternion_multiply, yaw_from_quaternion

__all__ = [
    "ROBOT_DESCRIPTION_SCHEMA",
    "FoxgloveOutput",
    "FoxgloveScene",
    "UrdfJoint",
    "foxglove_channels",
    "foxglove_prefix",
    "scene_for",
    "urdf_joints",
    "viewable_urdf",
]

ROOT_FRAME = "run"
BODY_FRAME = "base_link"

# The URDF for the 3D panel's "topic" source: one string field ``data``, as std_msgs/String.
ROBOT_DESCRIPTION_SCHEMA = foxglove.Schema(
    name="std_msgs/String",
    encoding="jsonschema",
    data=json.dumps(
        {"type": "object", "properties": {"data": {"type": "string"}}, "required": ["data"]}
    ).encode(),
)

# name below the prefix -> the Foxglove schema of its messages
_CHANNEL_SCHEMAS: dict[str, Callable[[], foxglove.Schema]] = {
    "tf": FrameTransforms.get_schema,
    "zones": SceneUpdate.get_schema,
    "trail": SceneUpdate.get_schema,
    "archive": SceneUpdate.get_schema,
    "candidates": SceneUpdate.get_schema,
    "log": Log.get_schema,
    "robot_description": lambda: ROBOT_DESCRIPTION_SCHEMA,
}


_EXPLORE = Color(r=0.20, g=0.45, b=0.95, a=1.0)
_RECOVER = Color(r=0.95, g=0.55, b=0.10, a=1.0)
_RUNNING = Color(r=0.6, g=0.6, b=0.6, a=1.0)
_EXPLORATION_ZONE = Color(r=0.2, g=0.8, b=0.3, a=1.0)
_RECOVERY_ZONE = Color(r=0.95, g=0.3, b=0.2, a=1.0)
_CANDIDATE = Color(r=0.7, g=0.7, b=0.7, a=0.6)
_LOG_LEVELS = {
    "zone_exit": LogLevel.Warning,
    "preemption": LogLevel.Warning,
    "hold": LogLevel.Warning,
    "resume": LogLevel.Info,
    "stop": LogLevel.Error,
    "fault": LogLevel.Error,
}


def foxglove_prefix(robot: str) -> str:
    """Where a robot's Foxglove channels live: beside its bus keys, ``rfqd/<robot>/foxglove``."""
    return f"rfqd/{robot}/{VIEW_SEGMENT}"


def foxglove_channels(robot: str) -> dict[str, foxglove.Schema]:
    """Every Foxglove channel of ``robot``: topic -> schema (encoding protobuf, but the
    robot description, which is JSON)."""
    prefix = foxglove_prefix(robot)
    return {f"{prefix}/{name}": schema() for name, schema in _CHANNEL_SCHEMAS.items()}


@dataclass(frozen=True)
class FoxgloveOutput:
    """One encoded Foxglove message: the channel's topic, its schema, the bytes.

    ``latch_key`` names what a client joining late needs of it (the zones, the archive, one
    execution's trail...): the live server keeps the newest message of each key and re-sends
    them when a client subscribes; ``unlatch`` names keys this message ends (a trail segment
    deleted). Transforms and logs are not latched."""

    topic: str
    schema: foxglove.Schema
    data: bytes
    latch_key: str | None = None
    unlatch: tuple[str, ...] = ()


@dataclass(frozen=True)
class UrdfJoint:
    """A URDF joint: parent and child links, origin (m, rad) and axis."""

    name: str
    kind: str
    parent: str
    child: str
    xyz_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    axis: tuple[float, float, float]


def _floats(text: str | None, default: str) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in (text or default).split())
    return x, y, z


def urdf_joints(urdf: str) -> list[UrdfJoint]:
    """The joints of a URDF text, in document order."""
    joints = []
    for joint in ET.fromstring(urdf).iter("joint"):
        origin = joint.find("origin")
        axis = joint.find("axis")
        joints.append(
            UrdfJoint(
                name=joint.attrib["name"], kind=joint.attrib.get("type", "fixed"),
                parent=joint.find("parent").attrib["link"],  # type: ignore[union-attr]
                child=joint.find("child").attrib["link"],  # type: ignore[union-attr]
                xyz_m=_floats(origin.get("xyz") if origin is not None else None, "0 0 0"),
                rpy_rad=_floats(origin.get("rpy") if origin is not None else None, "0 0 0"),
                axis=_floats(axis.get("xyz") if axis is not None else None, "1 0 0"),
            )
        )  # fmt: skip
    return joints


def viewable_urdf(urdf: str) -> str:
    """``urdf`` as the 3D panel can draw it: capsules (which URDF viewers do not know)
    become cylinders of the same radius and length; joints and frames are untouched."""
    return urdf.replace("<capsule ", "<cylinder ")


def _from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF's fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    q = quaternion_multiply(_about((0, 0, 1), yaw), _about((0, 1, 0), pitch))
    return quaternion_multiply(q, _about((1, 0, 0), roll))


def _tilt_of(q: np.ndarray) -> np.ndarray:
    """The roll-and-pitch part of an orientation: ``q`` with its heading taken off."""
    return quaternion_multiply(_about((0, 0, 1), -yaw_from_quaternion(q)), q)


def _timestamp(time_s: float) -> Timestamp:
    whole = math.floor(time_s)
    return Timestamp(int(whole), int((time_s - whole) * 1e9))


def _transform(time_s: float, parent: str, child: str, xyz: tuple[float, float, float],
               q: np.ndarray) -> FrameTransform:  # fmt: skip
    return FrameTransform(
        timestamp=_timestamp(time_s), parent_frame_id=parent, child_frame_id=child,
        translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
        rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )  # fmt: skip


def _circle(radius_m: float, color: Color, segments: int = 72) -> LinePrimitive:
    points = [
        Point3(x=radius_m * math.cos(a), y=radius_m * math.sin(a), z=0.0)
        for a in (2 * math.pi * i / segments for i in range(segments))
    ]
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop, thickness=0.006, points=points, color=color
    )


def _fitness_colour(fraction: float) -> Color:
    """Red (0, the archive's worst) through yellow to green (1, its best)."""
    f = min(max(fraction, 0.0), 1.0)
    return Color(r=min(1.0, 2 * (1 - f)), g=min(1.0, 2 * f), b=0.1, a=1.0)


def _points_entity(
    time_s: float, entity_id: str, descriptors: list[tuple[float, float]], colours: list[Color],
    size_m: float,
) -> SceneEntity:  # fmt: skip
    size = Vector3(x=size_m, y=size_m, z=size_m)
    spheres = [
        SpherePrimitive(pose=Pose(position=Vector3(x=d[0], y=d[1], z=0.0)), size=size, color=c)
        for d, c in zip(descriptors, colours, strict=True)
    ]
    return SceneEntity(
        timestamp=_timestamp(time_s), frame_id=ROOT_FRAME, id=entity_id, spheres=spheres
    )


@dataclass
class _Segment:
    """The body's path during one execution (run frame, m): entity ``trail/<index>``."""

    index: int
    mode: str | None
    points: list[tuple[float, float]]


class FoxgloveScene:
    """Turns bus messages into Foxglove messages (see the module docstring).

    Args:
        robot: ``run.name``; names the channels (:func:`foxglove_channels`).
        urdf: the robot's URDF text; its joints are moved by ``/joints``.
        trail_executions: how many past executions the trail shows.
        candidates: also draw the BSP's candidates.
    """

    # The trail keeps a point once the body moved this far (m): a 10 s execution at 50 Hz
    # is 500 states, most of them a millimetre apart.
    TRAIL_STEP_M = 0.005

    def __init__(
        self, robot: str, urdf: str, *, trail_executions: int = 20, candidates: bool = False
    ) -> None:
        self.robot = robot
        self._channels = foxglove_channels(robot)
        self._prefix = foxglove_prefix(robot)
        self._urdf = viewable_urdf(urdf)
        self._joints = urdf_joints(urdf)
        self._moving = [j for j in self._joints if j.kind in ("revolute", "continuous")]
        self._origins = {j.name: _from_rpy(*j.rpy_rad) for j in self._joints}
        self._tilt = np.array([0.0, 0.0, 0.0, 1.0])
        # One entity per execution, sent when it ends (the running one: as it grows), so a
        # recording holds each point about once; the oldest is deleted past the limit.
        self._trail: deque[_Segment] = deque()
        self._trail.append(_Segment(0, None, []))
        self._trail_executions = trail_executions
        self._zones: tuple[float, float] | None = None
        self._draw_candidates = candidates
        self._description_sent = False

    def _out(
        self, name: str, data: bytes, latch_key: str | None = None, unlatch: tuple[str, ...] = ()
    ) -> FoxgloveOutput:
        topic = f"{self._prefix}/{name}"
        return FoxgloveOutput(topic, self._channels[topic], data, latch_key, unlatch)

    def robot_description(self) -> FoxgloveOutput:
        """The URDF on ``<prefix>/robot_description`` (the 3D panel's URDF layer)."""
        data = json.dumps({"data": self._urdf}).encode()
        return self._out("robot_description", data, latch_key="robot_description")

    def translate(self, message: msg.Message, time_s: float) -> list[FoxgloveOutput]:
        """The Foxglove messages ``message`` (received at ``time_s``, the log time) makes.

        Returns:
            zero or more encoded messages; every Foxglove message carries ``time_s`` as
            its timestamp, so transforms and entities line up on one timeline.
        """
        out: list[FoxgloveOutput] = []
        if not self._description_sent:
            self._description_sent = True
            out.append(self.robot_description())
        if isinstance(message, msg.StateMessage):
            out.append(self._body(message, time_s))
            if self._extend_trail(message):
                out.append(self._segment_update(self._trail[-1], time_s))
        elif isinstance(message, msg.MocapMessage):
            if message.valid:
                self._tilt = _tilt_of(np.asarray(message.quaternion_xyzw))
        elif isinstance(message, msg.JointsMessage):
            out.append(self._joint_transforms(message.positions_rad, time_s))
        elif isinstance(message, msg.EpisodeMessage):
            out += self._end_segment(message.mode, time_s)
            out.append(self._log(time_s, LogLevel.Info, _episode_line(message), "episode"))
        elif isinstance(message, msg.ElitesMessage):
            out.append(self._archive(message, time_s))
        elif isinstance(message, msg.CandidatesMessage) and self._draw_candidates:
            entity = _points_entity(
                time_s, "candidates", list(message.descriptors_m),
                [_CANDIDATE] * len(message.descriptors_m), 0.012,
            )  # fmt: skip
            data = SceneUpdate(entities=[entity]).encode()
            out.append(self._out("candidates", data, latch_key="candidates"))
        elif isinstance(message, msg.SafetyMessage):
            level = _LOG_LEVELS.get(message.event, LogLevel.Warning)
            out.append(self._log(time_s, level, f"{message.event}: {message.cause}", "safety"))
        elif isinstance(message, msg.StatusMessage):
            zones = (message.exploration_radius_m, message.recovery_radius_m)
            if None not in zones and zones != self._zones:
                self._zones = zones  # type: ignore[assignment]
                out.append(self._zones_update(time_s))
        return out

    def _body(self, state: msg.StateMessage, time_s: float) -> FoxgloveOutput:
        q = quaternion_multiply(_about((0, 0, 1), state.pose.yaw_rad), self._tilt)
        xyz = (state.pose.x_m, state.pose.y_m, state.height_m)
        tf = _transform(time_s, ROOT_FRAME, BODY_FRAME, xyz, q)
        return self._out("tf", FrameTransforms(transforms=[tf]).encode())

    def _joint_transforms(self, positions_rad: list[float], time_s: float) -> FoxgloveOutput:
        angles = dict(zip((j.name for j in self._moving), positions_rad, strict=False))
        transforms = []
        for joint in self._joints:
            q = self._origins[joint.name]
            if joint.name in angles:
                q = quaternion_multiply(q, _about(joint.axis, angles[joint.name]))
            transforms.append(_transform(time_s, joint.parent, joint.child, joint.xyz_m, q))
        return self._out("tf", FrameTransforms(transforms=transforms).encode())

    def _extend_trail(self, state: msg.StateMessage) -> bool:
        """Add the body's position to the running segment; True if it grew."""
        points = self._trail[-1].points
        x, y = state.pose.x_m, state.pose.y_m
        if points and math.hypot(x - points[-1][0], y - points[-1][1]) < self.TRAIL_STEP_M:
            return False
        points.append((x, y))
        # A redraw per 10 points: the view stays live without an update per 50 Hz state.
        return len(points) % 10 == 0

    def _segment_update(self, segment: _Segment, time_s: float) -> FoxgloveOutput:
        color = {"explore": _EXPLORE, "recover": _RECOVER}.get(segment.mode or "", _RUNNING)
        lines = []
        if len(segment.points) >= 2:
            lines.append(
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip, thickness=0.004, color=color,
                    points=[Point3(x=x, y=y, z=0.002) for x, y in segment.points],
                )
            )  # fmt: skip
        entity_id = f"trail/{segment.index}"
        entity = SceneEntity(
            timestamp=_timestamp(time_s), frame_id=ROOT_FRAME, id=entity_id, lines=lines
        )
        return self._out("trail", SceneUpdate(entities=[entity]).encode(), latch_key=entity_id)

    def _end_segment(self, mode: str, time_s: float) -> list[FoxgloveOutput]:
        """The running execution ended in ``mode``: draw it in its colour, start the next
        where it ended, and delete what falls out of the last ``trail_executions``."""
        ended = self._trail[-1]
        ended.mode = mode
        out = [self._segment_update(ended, time_s)]
        self._trail.append(_Segment(ended.index + 1, None, ended.points[-1:]))
        while len(self._trail) > self._trail_executions + 1:
            gone = self._trail.popleft()
            entity_id = f"trail/{gone.index}"
            deletion = SceneEntityDeletion(
                timestamp=_timestamp(time_s), type=SceneEntityDeletionType.MatchingId,
                id=entity_id,
            )  # fmt: skip
            data = SceneUpdate(deletions=[deletion]).encode()
            out.append(self._out("trail", data, unlatch=(entity_id,)))
        return out

    def _zones_update(self, time_s: float) -> FoxgloveOutput:
        assert self._zones is not None
        exploration_m, recovery_m = self._zones
        origin = ArrowPrimitive(
            pose=Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1)),
            shaft_length=0.08, shaft_diameter=0.01, head_length=0.03, head_diameter=0.025,
            color=Color(r=1, g=1, b=1, a=1),
        )  # fmt: skip
        entity = SceneEntity(
            timestamp=_timestamp(time_s), frame_id=ROOT_FRAME, id="zones",
            lines=[_circle(exploration_m, _EXPLORATION_ZONE), _circle(recovery_m, _RECOVERY_ZONE)],
            arrows=[origin],
        )  # fmt: skip
        return self._out("zones", SceneUpdate(entities=[entity]).encode(), latch_key="zones")

    def _archive(self, elites: msg.ElitesMessage, time_s: float) -> FoxgloveOutput:
        fitness = elites.fitnesses
        low, high = (min(fitness), max(fitness)) if fitness else (0.0, 1.0)
        span = high - low
        colours = [_fitness_colour((f - low) / span if span > 0 else 1.0) for f in fitness]
        entity = _points_entity(time_s, "archive", list(elites.descriptors_m), colours, 0.02)
        return self._out("archive", SceneUpdate(entities=[entity]).encode(), latch_key="archive")

    def _log(self, time_s: float, level: LogLevel, text: str, name: str) -> FoxgloveOutput:
        log = Log(timestamp=_timestamp(time_s), level=level, message=text, name=f"rfqd-rt/{name}")
        return self._out("log", log.encode())


def scene_for(robot: str, config: FoxgloveConfig) -> FoxgloveScene:
    """The scene of ``robot`` (the Qutee's URDF) with ``config``'s trail and candidates."""
    return FoxgloveScene(
        robot, qutee_urdf(), trail_executions=config.trail_executions,
        candidates=config.candidates,
    )  # fmt: skip


def _episode_line(e: msg.EpisodeMessage) -> str:
    return (
        f"execution #{e.index + 1}: {e.mode} ({e.reason}) {e.outcome}, descriptor "
        f"({e.descriptor_m[0]:+.3f}, {e.descriptor_m[1]:+.3f}) m, fitness {e.fitness:+.3f}, "
        f"{e.verdict}"
    )
