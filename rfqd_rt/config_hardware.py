"""The world's configuration: the robot's shared properties, the pybullet Qutee, the mocap
stream (simulated, or the real system's expected behaviour), the servos and the tracker."""

from __future__ import annotations

import dataclasses
from typing import Literal

from rfqd_rt.config_schema import ConfigError, key

__all__ = [
    "QUTEE_SERVO_IDS",
    "XL330_BAUDRATES",
    "MocapConfig",
    "RobotConfig",
    "ServosConfig",
    "SimConfig",
    "TrackerConfig",
]

# The Qutee's servo ids in rfqd_rt.controller.JOINT_NAMES order: leg L's shoulder, elbow and
# wrist are L1, L2, L3.
QUTEE_SERVO_IDS = (11, 12, 13, 21, 22, 23, 31, 32, 33, 41, 42, 43)
_QUTEE_LIMITS_RAD = (1.5708, 0.7854, 0.7854) * 4
XL330_BAUDRATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RobotConfig:
    """Properties shared by the simulated and the real robot."""

    control_hz: float = key(50.0, "rate at which joint targets are streamed (Hz)", gt=0, le=1000)
    fall_tilt_rad: float = key(1.0, "body tilt from upright that counts as a fall (rad)", gt=0)
    stand_s: float = key(1.0, "time given to reach the neutral pose when standing (s)", ge=0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SimConfig:
    """The pybullet Qutee."""

    physics_hz: float = key(
        250.0, "physics step rate (Hz); a multiple of robot.control_hz", ge=60, le=10000
    )
    solver_iterations: int = key(
        20,
        "contact solver iterations per step (Bullet's 50 gives the same gaits, slower)",
        ge=1,
        le=500,
    )
    foot_friction: float = key(0.6, "Coulomb friction between feet and floor", gt=0, le=5)
    servo_max_torque_nm: float = key(0.52, "stall torque of an XL330-M288 at 5 V (N m)", gt=0)
    servo_max_speed_rad_s: float = key(10.8, "no-load speed of an XL330-M288 (rad/s)", gt=0)
    servo_position_gain: float = key(0.1, "pybullet position gain of the servo model", gt=0, le=1)
    servo_velocity_gain: float = key(1.0, "pybullet velocity gain of the servo model", ge=0, le=2)


@dataclasses.dataclass(frozen=True, kw_only=True)
class MocapConfig:
    """Motion capture (simulated stream, or the real system's expected behaviour)."""

    rate_hz: float = key(100.0, "frames per second", gt=0, le=1000)
    position_noise_m: float = key(0.001, "std of Gaussian noise on each position axis (m)", ge=0)
    orientation_noise_rad: float = key(0.005, "std of Gaussian noise on orientation (rad)", ge=0)
    latency_s: float = key(0.01, "delay between capture and delivery (s)", ge=0, le=1)
    dropout_probability: float = key(0.01, "probability that a frame is lost", ge=0, lt=1)
    outlier_probability: float = key(0.002, "probability that a frame is an outlier", ge=0, le=1)
    outlier_offset_m: float = key(0.1, "position error of an outlier frame (m)", ge=0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ServosConfig:
    """The real Qutee's Dynamixel bus (run.robot = "qutee"): 12 XL330-M288-T, Protocol 2.0."""

    port: str = key("/dev/ttyUSB0", "serial port of the U2D2")
    baudrate: int = key(3_000_000, "bus rate (bit/s): one the XL330 supports", gt=0)
    ids: tuple[int, ...] = key(
        QUTEE_SERVO_IDS, "servo ids in joint order (leg1 shoulder, elbow, wrist, leg2 ...)"
    )
    signs: tuple[int, ...] = key((1,) * 12, "+1 or -1 per joint: servo direction vs joint angle")
    offsets_rad: tuple[float, ...] = key(
        (0.0,) * 12, "joint angle at the servo's centre tick 2048, per joint (rad)"
    )
    lower_limits_rad: tuple[float, ...] = key(
        tuple(-x for x in _QUTEE_LIMITS_RAD), "lowest joint angle ever sent, per joint (rad)"
    )
    upper_limits_rad: tuple[float, ...] = key(
        _QUTEE_LIMITS_RAD, "highest joint angle ever sent, per joint (rad)"
    )
    model_number: int = key(1200, "model number every servo must report (1200: XL330-M288-T)", ge=0)
    return_delay_us: int = key(
        0, "servo reply delay written at start (us, even, 0-508)", ge=0, le=508
    )
    timeout_ms: float = key(10.0, "wait for a reply this long before retrying (ms)", gt=0)
    retries: int = key(2, "retries of a timed-out or corrupted transaction before a fault", ge=0)
    fast_sync_read: bool = key(True, "read all servos in one reply packet (fast sync read)")
    stand_tolerance_rad: float = key(
        0.05, "standing is done when every joint is this close (rad)", gt=0
    )

    def __post_init__(self) -> None:
        for name in ("ids", "signs", "offsets_rad", "lower_limits_rad", "upper_limits_rad"):
            if len(getattr(self, name)) != 12:
                raise ConfigError(
                    f"config: servos.{name}: must list 12 values (one per joint), "
                    f"got {len(getattr(self, name))}"
                )
        if len(set(self.ids)) != 12 or not all(0 <= i <= 252 for i in self.ids):
            raise ConfigError(
                f"config: servos.ids = {list(self.ids)}: must be 12 distinct ids in 0-252"
            )
        if any(sign not in (-1, 1) for sign in self.signs):
            raise ConfigError(f"config: servos.signs = {list(self.signs)}: each must be 1 or -1")
        for i, (low, high) in enumerate(
            zip(self.lower_limits_rad, self.upper_limits_rad, strict=True)
        ):
            if not low < high:
                raise ConfigError(
                    f"config: servos limits of joint {i}: lower {low} must be < upper {high}"
                )
        if self.baudrate not in XL330_BAUDRATES:
            raise ConfigError(
                f"config: servos.baudrate = {self.baudrate}: the XL330 supports "
                + ", ".join(map(str, XL330_BAUDRATES))
            )
        if self.return_delay_us % 2:
            raise ConfigError(
                f"config: servos.return_delay_us = {self.return_delay_us}: must be even "
                "(2 us steps)"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    """The real robot's motion capture (run.robot = "qutee")."""

    source: Literal["natnet", "zenoh"] = key(
        "natnet", "natnet: OptiTrack Motive's NatNet stream; zenoh: pose messages on a key"
    )
    rigid_body_id: int = key(1, "NatNet id of the robot's rigid body", ge=0)
    up_axis: Literal["z", "y"] = key("z", "the up axis Motive streams (Streaming settings)")
    server_address: str = key("127.0.0.1", "NatNet server (Motive) address")
    local_address: str = key("127.0.0.1", "this host's address on the mocap network")
    multicast: bool = key(False, "receive NatNet by multicast (else unicast)")
    multicast_address: str = key("239.255.42.99", "NatNet multicast group")
    command_port: int = key(1510, "NatNet command port", ge=1, le=65535)
    data_port: int = key(1511, "NatNet data port", ge=1, le=65535)
    connect_timeout_s: float = key(3.0, "wait this long for the NatNet server's answer (s)", gt=0)
    zenoh_key: str = key(
        "mocap/pose", "source zenoh: the key (below rfqd/<robot>/) of pose messages"
    )
