"""The project's own URDF of the Qutee quadruped, written from its dimensions.

Geometry follows the public Qutee model (Qutee_v2, ``simulation/robot_definition/qutee.xml``):
a 5 x 5 x 4 cm body; four legs whose shoulders sit 4.5 cm from the centre, 90 degrees apart
and 45 degrees off the heading (the body's +x axis points between the two front legs); each
leg a chain of three capsules of radius 1.3 cm: 5.6 cm (shoulder to elbow, horizontal),
8.1 cm (elbow to wrist, horizontal) and 9 cm (wrist to foot, pointing down).

Joint conventions (this project's, documented in :mod:`rfqd_rt.controller`):

- shoulder: vertical axis, positive turns the leg counter-clockwise seen from above, +-pi/2;
- elbow: horizontal axis, positive lowers the elbow-to-wrist link (pushes the foot down), +-pi/4;
- wrist: axis parallel to the elbow's, +-pi/4, so ``wrist = -elbow`` keeps the lower leg vertical.

Masses add up to 0.5 kg: 0.22 kg body (battery, board) and 70 g per leg, most of it the
three 18 g XL330 servos. Inertias are those of solid boxes and cylinders of the link sizes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from xml.sax.saxutils import escape

from rfqd_rt.controller import JOINT_NAMES, JOINTS_PER_LEG, N_LEGS

__all__ = ["FOOT_LINK_NAMES", "QuteeGeometry", "qutee_urdf"]

FOOT_LINK_NAMES: tuple[str, ...] = tuple(f"leg{leg}_foot" for leg in range(1, N_LEGS + 1))


@dataclass(frozen=True, kw_only=True)
class QuteeGeometry:
    """Dimensions (m), masses (kg), joint limits (rad) and servo limits of the Qutee."""

    body_size_m: tuple[float, float, float] = (0.05, 0.05, 0.04)
    shoulder_offset_m: float = 0.045
    upper_link_m: float = 0.056
    middle_link_m: float = 0.081
    lower_link_m: float = 0.09
    link_radius_m: float = 0.013
    body_mass_kg: float = 0.22
    link_masses_kg: tuple[float, float, float] = (0.03, 0.025, 0.015)
    shoulder_limit_rad: float = math.pi / 2
    elbow_limit_rad: float = math.pi / 4
    wrist_limit_rad: float = math.pi / 4
    servo_torque_nm: float = 0.52
    servo_speed_rad_s: float = 10.8

    @property
    def total_mass_kg(self) -> float:
        return self.body_mass_kg + N_LEGS * sum(self.link_masses_kg)

    @property
    def joint_limits_rad(self) -> tuple[float, ...]:
        """Symmetric limit of each of the 12 joints, in :data:`JOINT_NAMES` order."""
        per_leg = (self.shoulder_limit_rad, self.elbow_limit_rad, self.wrist_limit_rad)
        return per_leg * N_LEGS

    @property
    def standing_height_m(self) -> float:
        """Height of the body centre above the floor in the neutral pose."""
        return self.lower_link_m + self.link_radius_m


def _box_inertia(mass: float, size: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, z = size
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    """Inertia of a solid cylinder whose axis is its local z."""
    across = mass * (3 * radius * radius + length * length) / 12
    return (across, across, mass * radius * radius / 2)


def _inertial(mass: float, ixyz: tuple[float, float, float], xyz: str, rpy: str) -> str:
    ixx, iyy, izz = ixyz
    return (
        f'<inertial><origin xyz="{xyz}" rpy="{rpy}"/><mass value="{mass:.10g}"/>'
        f'<inertia ixx="{ixx:.10g}" iyy="{iyy:.10g}" izz="{izz:.10g}" ixy="0" ixz="0" iyz="0"/>'
        "</inertial>"
    )


def _capsule_link(name: str, mass: float, length: float, radius: float, along: str) -> str:
    """A capsule link from its frame origin along +x (``along='x'``) or -z (``'-z'``)."""
    if along == "x":
        xyz, rpy = f"{length / 2:.10g} 0 0", f"0 {math.pi / 2:.10g} 0"
    else:
        xyz, rpy = f"0 0 {-length / 2:.10g}", "0 0 0"
    shape = f'<capsule radius="{radius:.10g}" length="{length:.10g}"/>'
    return (
        f'<link name="{escape(name)}">'
        + _inertial(mass, _cylinder_inertia(mass, radius, length), xyz, rpy)
        + f'<visual><origin xyz="{xyz}" rpy="{rpy}"/><geometry>{shape}</geometry></visual>'
        + f'<collision><origin xyz="{xyz}" rpy="{rpy}"/><geometry>{shape}</geometry></collision>'
        + "</link>"
    )


def _revolute(name: str, parent: str, child: str, xyz: str, rpy: str, axis: str, limit: float,
              geometry: QuteeGeometry) -> str:  # fmt: skip
    return (
        f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
        f'<limit lower="{-limit:.10g}" upper="{limit:.10g}"'
        f' effort="{geometry.servo_torque_nm:.10g}" velocity="{geometry.servo_speed_rad_s:.10g}"/>'
        "</joint>"
    )


def qutee_urdf(geometry: QuteeGeometry | None = None) -> str:
    """URDF text of the Qutee; the 12 revolute joints are named as :data:`JOINT_NAMES`."""
    g = geometry or QuteeGeometry()
    bx, by, bz = g.body_size_m
    parts = [
        '<?xml version="1.0"?>',
        '<robot name="qutee">',
        '<link name="base_link">',
        _inertial(g.body_mass_kg, _box_inertia(g.body_mass_kg, g.body_size_m), "0 0 0", "0 0 0"),
        f'<visual><geometry><box size="{bx} {by} {bz}"/></geometry></visual>',
        f'<collision><geometry><box size="{bx} {by} {bz}"/></geometry></collision>',
        "</link>",
    ]
    upper_mass, middle_mass, lower_mass = g.link_masses_kg
    for leg in range(N_LEGS):
        heading = math.pi / 4 + leg * math.pi / 2  # front-left, rear-left, rear-right, front-right
        names = JOINT_NAMES[leg * JOINTS_PER_LEG : (leg + 1) * JOINTS_PER_LEG]
        upper, middle, lower = (f"leg{leg + 1}_{part}" for part in ("upper", "middle", "foot"))
        sx = g.shoulder_offset_m * math.cos(heading)
        sy = g.shoulder_offset_m * math.sin(heading)
        parts += [
            _capsule_link(upper, upper_mass, g.upper_link_m, g.link_radius_m, "x"),
            _capsule_link(middle, middle_mass, g.middle_link_m, g.link_radius_m, "x"),
            _capsule_link(lower, lower_mass, g.lower_link_m, g.link_radius_m, "-z"),
            _revolute(names[0], "base_link", upper, f"{sx:.10g} {sy:.10g} 0",
                      f"0 0 {heading:.10g}", "0 0 1", g.shoulder_limit_rad, g),
            _revolute(names[1], upper, middle, f"{g.upper_link_m:.10g} 0 0", "0 0 0", "0 1 0",
                      g.elbow_limit_rad, g),
            _revolute(names[2], middle, lower, f"{g.middle_link_m:.10g} 0 0", "0 0 0", "0 1 0",
                      g.wrist_limit_rad, g),
        ]  # fmt: skip
    parts.append("</robot>")
    return "\n".join(parts) + "\n"
