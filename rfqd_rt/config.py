"""Typed, validated experiment configuration.

Every parameter of an experiment lives in one frozen dataclass per TOML table. Each field is
declared with :func:`key`, which carries its allowed range and a one-line description; the
loader checks every value against the field's type and range and fails with one line naming
the key, the value and what is allowed. The defaults are the paper values and are restated,
with the same comments, in the shipped ``config.toml`` (a test keeps the two equal).

This module is pure: it parses TOML *text* and mappings; reading files is the caller's job.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import typing
from collections.abc import Mapping, Sequence
from typing import Any, Literal

__all__ = [
    "RESUME_OVERRIDABLE_KEYS",
    "RESUME_OVERRIDABLE_SECTIONS",
    "ArchiveConfig",
    "BusConfig",
    "ConfigError",
    "ControllerConfig",
    "EstimatorConfig",
    "ExperimentConfig",
    "FoxgloveConfig",
    "ImaginationConfig",
    "LearnerConfig",
    "MocapConfig",
    "ModelConfig",
    "NavigationConfig",
    "QDConfig",
    "RecordingConfig",
    "RecoveryConfig",
    "RobotConfig",
    "RunConfig",
    "ServosConfig",
    "SimConfig",
    "TrackerConfig",
    "VariationConfig",
    "WatchdogConfig",
    "ZonesConfig",
    "apply_overrides",
    "config_from_mapping",
    "config_to_mapping",
    "dotted_keys",
    "key",
    "parse_config",
    "resume_frozen_keys",
]


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range (one-line message)."""


def key(
    default: Any,
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> Any:
    """Declare a config field with its default, its description and its allowed range."""
    bounds = {"gt": gt, "ge": ge, "lt": lt, "le": le}
    return dataclasses.field(
        default=default,
        metadata={"doc": doc, "bounds": {k: v for k, v in bounds.items() if v is not None}},
    )


def _check_bounds(name: str, value: float, bounds: Mapping[str, float]) -> None:
    if isinstance(value, float) and math.isnan(value):
        raise ConfigError(f"config: {name} = nan: must be a number")
    tests = {
        "gt": (lambda v, b: v > b, "> {}"),
        "ge": (lambda v, b: v >= b, ">= {}"),
        "lt": (lambda v, b: v < b, "< {}"),
        "le": (lambda v, b: v <= b, "<= {}"),
    }
    for op, bound in bounds.items():
        if not tests[op][0](value, bound):
            allowed = " and ".join(tests[o][1].format(b) for o, b in bounds.items())
            raise ConfigError(f"config: {name} = {value!r}: must be {allowed}")


# ---------------------------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------------------------

# Later issues add the learning variants and the hardware robot to these.
Variant = Literal["rfqd", "no-da", "no-recovery", "map-elites", "random"]
RobotKind = Literal["sim", "qutee"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunConfig:
    """What to run and for how long."""

    robot: RobotKind = key(
        "sim",
        "which robot: 'sim' (the pybullet Qutee) or 'qutee' (the real one: [servos], [tracker])",
    )
    name: str = key("qutee", "robot name: the bus keys live under rfqd/<name>/")
    variant: Variant = key(
        "rfqd", "algorithm: rfqd, no-da, no-recovery, map-elites, or random (no learning)"
    )
    seed: int = key(0, "seed of every random generator of the run", ge=0)
    evaluations: int = key(0, "stop after this many real evaluations (0: no limit)", ge=0)
    duration_s: float = key(0.0, "stop after this much run time in seconds (0: no limit)", ge=0)
    speed: float = key(1.0, "simulated seconds per wall second (inf: as fast as possible)", gt=0)
    schedule: Literal["concurrent", "sequential"] = key(
        "concurrent",
        "concurrent: train and imagine while the robot walks; sequential: the paper's "
        "timing, the robot stands while the model trains",
    )

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            raise ConfigError(
                f"config: run.name = {self.name!r}: must be non-empty letters, digits, - or _"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    """The open-loop periodic gait of Cully et al. 2015, as on the Qutee."""

    period_s: float = key(1.0, "period of the gait (s)", gt=0)
    samples_per_period: int = key(100, "points sampled over one period", ge=4)
    smoothing_half_width: int = key(
        10, "half width of the Gaussian smoothing kernel (samples)", ge=0
    )
    smoothing_sigma: float = key(3.0, "standard deviation of the smoothing kernel (samples)", gt=0)
    shoulder_amplitude_rad: float = key(
        0.5,
        "largest shoulder swing (rad); kept well inside +-pi/2 so the robot cannot flip",
        gt=0,
        le=1.5708,
    )
    # +-pi/4 (the joint limit) let evolved extreme postures flip the robot every time.
    leg_amplitude_rad: float = key(
        0.6, "largest elbow and wrist angle (rad); the joints allow +-pi/4", gt=0, le=0.7854
    )
    execution_s: float = key(5.0, "duration of one execution of a controller (s)", gt=0)

    def __post_init__(self) -> None:
        if 2 * self.smoothing_half_width + 1 > self.samples_per_period:
            raise ConfigError(
                f"config: controller.smoothing_half_width = {self.smoothing_half_width}: "
                f"must be at most {(self.samples_per_period - 1) // 2} "
                f"(the kernel must fit in samples_per_period)"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ZonesConfig:
    """Safety zones around the start position."""

    exploration_radius_m: float = key(0.5, "radius of the exploration disc (m)", gt=0)
    recovery_radius_m: float = key(0.75, "outer radius of the recovery ring (m)", gt=0)
    beta_m: float = key(0.3, "safety buffer of the exploration parameter (m)", ge=0)

    def __post_init__(self) -> None:
        if self.recovery_radius_m <= self.exploration_radius_m:
            raise ConfigError(
                f"config: zones.recovery_radius_m = {self.recovery_radius_m}: must be > "
                f"zones.exploration_radius_m ({self.exploration_radius_m})"
            )
        if self.beta_m >= self.exploration_radius_m:
            raise ConfigError(
                f"config: zones.beta_m = {self.beta_m}: must be < "
                f"zones.exploration_radius_m ({self.exploration_radius_m})"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ArchiveConfig:
    """Unstructured archive (Cully & Demiris 2018)."""

    l_m: float = key(0.045, "distance threshold between elites in descriptor space (m)", gt=0)
    k: int = key(15, "neighbours averaged for novelty", ge=1)
    eps: float = key(0.1, "exclusive epsilon-dominance margin", ge=0, lt=1)
    coverage_range_m: float = key(
        0.5, "coverage grid spans [-range, range] on each descriptor axis (m)", gt=0
    )
    coverage_cells: int = key(20, "coverage grid cells per descriptor axis", ge=1)


@dataclasses.dataclass(frozen=True, kw_only=True)
class VariationConfig:
    """Iso+LineDD (Vassiliades & Mouret 2018)."""

    sigma_iso: float = key(0.01, "isotropic Gaussian mutation strength", ge=0)
    sigma_line: float = key(0.2, "spread along the line between the two parents", ge=0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class QDConfig:
    """Quality-diversity loop."""

    initial_random: int = key(10, "random controllers executed before variation starts", ge=1)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """Probabilistic ensemble dynamics model."""

    members: int = key(4, "ensemble members", ge=1)
    hidden_layers: int = key(2, "hidden layers per member", ge=1)
    hidden_units: int = key(500, "units per hidden layer", ge=1)
    retrain_every: int = key(10, "retrain after this many new real evaluations", ge=1)
    step_hz: float = key(10.0, "model steps per second (a divisor of robot.control_hz)", gt=0)
    learning_rate: float = key(
        3e-3, "Adam learning rate (1e-3 in mbrl-lib; 3e-3 measured better here)", gt=0
    )
    weight_decay: float = key(5e-5, "Adam weight decay", ge=0)
    batch_size: int = key(256, "transitions per member per training step", ge=1)
    max_epochs: int = key(50, "most epochs of one retraining", ge=1)
    patience: int = key(5, "epochs without holdout improvement before stopping", ge=1)
    holdout_fraction: float = key(
        0.1, "share of the transitions kept out for early stopping", gt=0, lt=1
    )
    max_holdout: int = key(5000, "most transitions in the holdout set", ge=1)
    buffer_capacity: int = key(
        200_000, "transitions kept in the replay buffer (oldest dropped first)", ge=1
    )
    device: str = key("cpu", "torch device of the model (cpu, cuda, cuda:1, ...)")
    threads: int = key(0, "torch threads for training and rollouts (0: torch's default)", ge=0)

    def __post_init__(self) -> None:
        if not re.fullmatch(r"cpu|cuda(:\d+)?|mps", self.device):
            raise ConfigError(
                f"config: model.device = {self.device!r}: must be cpu, cuda, cuda:N or mps"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ImaginationConfig:
    """QD in imagination and the behaviour selection policy."""

    batch_size: int = key(256, "imagined offspring per batch (one batched rollout)", ge=1)
    batches_per_evaluation: int = key(
        4, "most imagined batches per real evaluation (while it walks, or stands: sequential)", ge=0
    )
    priority: Literal["novelty", "safety", "disagreement"] = key(
        "novelty", "how the BSP ranks safe candidates: novelty, safety or disagreement"
    )
    shortlist: int = key(
        64, "best candidates re-predicted from the robot's current state (0: none)", ge=0
    )
    disagreement_penalty: float = key(
        1.0, "novelty is discounted by this times the model disagreement (m per m)", ge=0
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class RecoveryConfig:
    """Recovery policy and controller update."""

    alpha: float = key(0.8, "weight of a new measurement in the controller update", ge=0, le=1)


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
class EstimatorConfig:
    """Kalman filter of the mocap pose."""

    # 3 m/s^2 was too stiff for the Qutee's sway: the gate rejected 20 % of valid frames.
    acceleration_noise_m_s2: float = key(
        10.0, "std of the unmodelled body acceleration (m/s^2)", gt=0
    )
    angular_acceleration_noise_rad_s2: float = key(
        100.0, "std of the unmodelled angular acceleration (rad/s^2)", gt=0
    )
    initial_velocity_std_m_s: float = key(0.3, "initial uncertainty of the velocity (m/s)", gt=0)
    initial_angular_velocity_std_rad_s: float = key(
        3.0, "initial uncertainty of the angular velocity (rad/s)", gt=0
    )
    gate_chi2: float = key(
        22.46, "outlier gate: squared Mahalanobis distance (chi2, 6 dof, 99.9 %)", gt=0
    )
    max_consecutive_rejections: int = key(
        10, "rejected frames in a row after which the filter restarts from the measurements", ge=1
    )
    reinit_after_s: float = key(
        0.5, "a gap without accepted frames this long restarts the filter (s)", gt=0
    )
    # A frame the gate rejects but that is physically reachable from the last accepted one
    # is a manoeuvre, not an outlier (a fast wobble reached 500 rad/s^2 and was rejected
    # for 100 ms while the estimate coasted to a false fall).
    max_speed_m_s: float = key(
        1.0,
        "fastest the body can move: a farther jump between frames is an outlier (m/s)",
        gt=0,
    )
    max_angular_rate_rad_s: float = key(
        40.0,
        "fastest the body can turn: a larger change between frames is an outlier (rad/s)",
        gt=0,
    )
    jump_m: float = key(
        0.25,
        "a restart that moves the body farther than this is a jump of the tracking (m)",
        gt=0,
    )
    clock_jump_back_s: float = key(
        0.5, "a frame this much older than the last one: the source clock was reset (s)", gt=0
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class BusConfig:
    """zenoh session."""

    mode: Literal["peer", "client"] = key("peer", "zenoh mode: peer or client (of a router)")
    listen: tuple[str, ...] = key(
        ("tcp/127.0.0.1:7447",), "zenoh endpoints to listen on (loopback only by default)"
    )
    connect: tuple[str, ...] = key((), "zenoh endpoints to connect to (a router or a peer)")
    multicast_scouting: bool = key(False, "discover peers by UDP multicast (off: no network)")
    max_message_bytes: int = key(
        1_000_000,
        "drop (and count) a JSON message from another session larger than this, unread "
        "(bytes; the largest real one, an execution's transitions, is about 200 kB)",
        ge=1000,
    )
    max_backlog_bytes: int = key(
        256_000_000,
        "drop (and count) payloads from other sessions while this much waits for the loop "
        "(bytes; a flood must not eat the memory; a resumed run's sync is up to ~150 MB)",
        ge=1_000_000,
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class WatchdogConfig:
    """Safety: preemption on leaving the exploration zone, stops on danger."""

    preempt_on_exploration_exit: bool = key(
        True, "abort an exploring controller when the robot leaves the exploration zone"
    )
    mocap_stale_s: float = key(
        0.5, "stop when no usable mocap frame arrived for this long (s)", gt=0
    )
    on_safety_stop: Literal["auto", "halt", "end"] = key(
        "auto",
        "after a stop: halt until an operator resumes, end the run, or auto "
        "(end in simulation, halt on hardware)",
    )
    status_period_s: float = key(1.0, "period of the /status heartbeat (s)", gt=0)
    max_coast_s: float = key(
        0.05,
        "do not act on a state the estimator predicted this long past its last accepted frame (s)",
        gt=0,
    )
    tip_min_tilt_rad: float = key(
        0.5, "a tilt above this that is rising towards robot.fall_tilt_rad is tipping (rad)", gt=0
    )
    tip_horizon_s: float = key(
        0.0,
        "preempt (and stand) when the tilt, at its rate, would pass the fall limit within this "
        "(s; 0: off, the default until tuned: 0.25 catches a flipping controller but also "
        "preempted 55 % of a soak run's executions)",
        ge=0,
    )


# The Qutee's servo ids in rfqd_rt.controller.JOINT_NAMES order: leg L's shoulder, elbow and
# wrist are L1, L2, L3.
QUTEE_SERVO_IDS = (11, 12, 13, 21, 22, 23, 31, 32, 33, 41, 42, 43)
_QUTEE_LIMITS_RAD = (1.5708, 0.7854, 0.7854) * 4
XL330_BAUDRATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)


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


@dataclasses.dataclass(frozen=True, kw_only=True)
class NavigationConfig:
    """rfqd-rt navigate: A* through a maze and Reset-free Trial-and-Error with a repertoire."""

    robot_radius_m: float = key(0.18, "walls are grown by this much for planning (m)", ge=0)
    collision_radius_m: float = key(
        0.12, "a move may not bring the robot's centre this close to a wall (m)", ge=0
    )
    grid_resolution_m: float = key(0.02, "occupancy grid cell size (m)", gt=0)
    waypoint_distance_m: float = key(0.3, "aim this far along the A* path (m)", gt=0)
    goal_tolerance_m: float = key(0.05, "the goal is reached within this distance (m)", gt=0)
    max_actions: int = key(100, "a trial fails after this many actions", ge=1)
    stop_on_collision: bool = key(False, "end a trial (failed) at its first touch of a wall")
    learning: bool = key(True, "update the repertoire's GP with each action's outcome (RTE)")
    gp_length_scale_m: float = key(0.1, "GP kernel length scale in descriptor space (m)", gt=0)
    gp_signal_var_m2: float = key(0.01, "GP prior variance of the displacement outputs (m^2)", gt=0)
    gp_heading_signal_var: float = key(0.1, "GP prior variance of the heading outputs", gt=0)
    gp_noise_var: float = key(0.001, "GP observation noise variance", gt=0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class LearnerConfig:
    """The learner node: where training and imagination run, and what they cost in simulation."""

    mode: Literal["local", "remote"] = key(
        "local",
        "local: the daemon spawns its learner process; remote: use one already on the bus "
        "(rfqd-rt learner)",
    )
    cost: Literal["modelled", "measured", "wall"] = key(
        "modelled",
        "simulation: a learner job takes the simulated time the cost model gives it "
        "(modelled, reproducible) or its own wall duration (measured); wall: results are "
        "used when they arrive, as on hardware (not reproducible)",
    )
    compute_scale: float = key(
        1.0, "simulated cost = cost x this: > 1 a slower robot computer, < 1 a faster one", gt=0
    )
    train_s_per_sample_epoch: float = key(
        1.0e-4, "modelled training time per transition and epoch (s; rfqd-rt calibrate)", gt=0
    )
    rollout_s_per_call: float = key(
        0.008, "modelled fixed time of one batched rollout (s; rfqd-rt calibrate)", ge=0
    )
    rollout_s_per_candidate: float = key(
        1.1e-3, "modelled rollout time per imagined controller (s; rfqd-rt calibrate)", gt=0
    )
    job_overhead_s: float = key(
        0.002, "modelled fixed time of every learner job: messages, bookkeeping (s)", gt=0
    )
    timeout_s: float = key(
        30.0, "a learner silent this long (wall s) while a job is due is declared lost", gt=0
    )
    connect_timeout_s: float = key(
        60.0,
        "how long a run waits (wall s) for its learner to come up before going on without",
        gt=0,
    )
    fallback_candidates: int = key(
        256, "imagined candidates the daemon keeps to select from if the learner is lost", ge=0
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class RecordingConfig:
    """Run directories and MCAP recording."""

    root: str = key("runs", "folder that holds one sub-folder per run")
    mcap: bool = key(True, "record every bus message to run.mcap")
    flush_interval_s: float = key(1.0, "longest time between two flushes of run.mcap (s)", gt=0)
    checkpoints: bool = key(True, "checkpoint after every execution (needed by run --resume)")
    checkpoint_fsync: bool = key(
        True, "force each checkpoint to disk (survives a host power loss, not only a crash)"
    )
    # Measured: an hour of RF-QD recorded every stream at full rate (~170 MB) and every
    # model (~5 MB each, 70 an hour); these defaults keep an hour under 100 MB.
    rates: tuple[str, ...] = key(
        ("mocap=25", "state=25", "joints=10", "command=10"),
        "most messages per second recorded of a stream, as 'topic=hz' (mocap, state, "
        "joints, command); the bus itself is not thinned",
    )
    weights_every: int = key(
        20,
        "record the model weights of every N-th version (the checkpoint keeps the latest)",
        ge=1,
    )
    foxglove: bool = key(
        True,
        "also record the Foxglove-schema channels (rfqd/<name>/foxglove/*: transforms, "
        "scene, log) so Foxglove draws the robot from run.mcap alone",
    )

    def __post_init__(self) -> None:
        self.stream_rates_hz()  # refuse a bad entry at load time, in one line

    def stream_rates_hz(self) -> dict[str, float]:
        """``rates`` as ``{topic: hz}``."""
        out: dict[str, float] = {}
        streams = ("mocap", "state", "joints", "command")
        for entry in self.rates:
            topic, sep, value = entry.partition("=")
            try:
                hz = float(value)
            except ValueError:
                hz = math.nan
            if not sep or topic.strip() not in streams or not hz > 0:
                raise ConfigError(
                    f"config: recording.rates entry {entry!r}: must be 'topic=hz' with topic "
                    f"one of {', '.join(streams)} and hz > 0 (e.g. 'mocap=25')"
                )
            out[topic.strip()] = hz
        return out


@dataclasses.dataclass(frozen=True, kw_only=True)
class FoxgloveConfig:
    """The live Foxglove view: a WebSocket server in the daemon (rfqd-rt foxglove: a bridge)."""

    enabled: bool = key(False, "serve the Foxglove WebSocket protocol from the daemon")
    host: str = key("127.0.0.1", "address the server binds (loopback only by default)")
    port: int = key(8765, "TCP port of the server (0: any free port, printed)", ge=0, le=65535)
    trail_executions: int = key(20, "how many past executions the trail in the 3D view shows", ge=0)
    candidates: bool = key(False, "also draw the BSP's candidates' predicted descriptors")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExperimentConfig:
    """The whole experiment: one attribute per TOML table."""

    run: RunConfig = dataclasses.field(default_factory=RunConfig)
    controller: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)
    zones: ZonesConfig = dataclasses.field(default_factory=ZonesConfig)
    archive: ArchiveConfig = dataclasses.field(default_factory=ArchiveConfig)
    variation: VariationConfig = dataclasses.field(default_factory=VariationConfig)
    qd: QDConfig = dataclasses.field(default_factory=QDConfig)
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    imagination: ImaginationConfig = dataclasses.field(default_factory=ImaginationConfig)
    recovery: RecoveryConfig = dataclasses.field(default_factory=RecoveryConfig)
    robot: RobotConfig = dataclasses.field(default_factory=RobotConfig)
    sim: SimConfig = dataclasses.field(default_factory=SimConfig)
    mocap: MocapConfig = dataclasses.field(default_factory=MocapConfig)
    estimator: EstimatorConfig = dataclasses.field(default_factory=EstimatorConfig)
    bus: BusConfig = dataclasses.field(default_factory=BusConfig)
    watchdog: WatchdogConfig = dataclasses.field(default_factory=WatchdogConfig)
    recording: RecordingConfig = dataclasses.field(default_factory=RecordingConfig)
    servos: ServosConfig = dataclasses.field(default_factory=ServosConfig)
    tracker: TrackerConfig = dataclasses.field(default_factory=TrackerConfig)
    navigation: NavigationConfig = dataclasses.field(default_factory=NavigationConfig)
    learner: LearnerConfig = dataclasses.field(default_factory=LearnerConfig)
    foxglove: FoxgloveConfig = dataclasses.field(default_factory=FoxgloveConfig)

    def __post_init__(self) -> None:
        ratio = self.robot.control_hz / self.model.step_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"config: model.step_hz = {self.model.step_hz}: must divide robot.control_hz "
                f"({self.robot.control_hz}) into whole control ticks"
            )
        if self.robot.control_hz > self.sim.physics_hz:
            raise ConfigError(
                f"config: robot.control_hz = {self.robot.control_hz}: must be <= "
                f"sim.physics_hz ({self.sim.physics_hz})"
            )


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------


def _type_name(tp: Any) -> str:
    if typing.get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if typing.get_origin(tp) is tuple:
        element = typing.get_args(tp)[0]
        return f"a list of {({str: 'strings', int: 'integers', float: 'numbers'})[element]}"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(
        tp, str(tp)
    )


def _coerce(name: str, value: Any, tp: Any) -> Any:
    """Return ``value`` as type ``tp`` or raise ConfigError; never converts across kinds."""
    origin = typing.get_origin(tp)
    wrong = ConfigError(f"config: {name} = {value!r}: must be {_type_name(tp)}")
    if origin is Literal:
        if value not in typing.get_args(tp) or isinstance(value, bool):
            raise wrong
        return value
    if origin is tuple:
        element = typing.get_args(tp)[0]
        if not isinstance(value, list | tuple):
            raise wrong
        try:
            return tuple(_coerce(name, v, element) for v in value)
        except ConfigError:
            raise wrong from None
    if tp is bool:
        if not isinstance(value, bool):
            raise wrong
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise wrong
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise wrong
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise wrong
        return value
    raise TypeError(f"unsupported config type {tp!r} for {name}")  # a bug in this module


def config_from_mapping(mapping: Mapping[str, Any], cls: type = ExperimentConfig, prefix: str = ""):
    """Build and validate ``cls`` from a (TOML-like) mapping; missing keys take the defaults."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name in mapping:
        if name not in fields:
            where = f"[{prefix[:-1]}]" if prefix else "the top level"
            raise ConfigError(
                f"config: unknown key '{prefix}{name}' in {where} (allowed: {', '.join(fields)})"
            )
    values: dict[str, Any] = {}
    for name, field in fields.items():
        if name not in mapping:
            continue
        full = prefix + name
        tp = hints[name]
        raw = mapping[name]
        if dataclasses.is_dataclass(tp):
            if not isinstance(raw, Mapping):
                raise ConfigError(f"config: {full} = {raw!r}: must be a table [{full}]")
            values[name] = config_from_mapping(raw, tp, prefix=full + ".")
            continue
        value = _coerce(full, raw, tp)
        if isinstance(value, int | float) and not isinstance(value, bool):
            _check_bounds(full, value, field.metadata.get("bounds", {}))
        values[name] = value
    return cls(**values)


Override = str | tuple[str, Any]


def parse_config(text: str, overrides: Sequence[Override] = (), *, source: str = "config") -> Any:
    """Parse TOML text, apply overrides (``"section.key=value"`` strings or
    ``("section.key", value)`` pairs) and validate the result."""
    try:
        mapping = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    return config_from_mapping(apply_overrides(mapping, overrides))


def _parse_override_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word is a string: run.variant=rfqd


def apply_overrides(mapping: Mapping[str, Any], overrides: Sequence[Override]) -> dict[str, Any]:
    """Return a copy of ``mapping`` with each override set (see :func:`parse_config`)."""
    result: dict[str, Any] = {
        k: dict(v) if isinstance(v, Mapping) else v for k, v in mapping.items()
    }
    for item in overrides:
        if isinstance(item, tuple):
            path, value = item
            sep = "="
        else:
            path, sep, raw = item.partition("=")
            value = _parse_override_value(raw.strip())
        parts = path.strip().split(".")
        if not sep or len(parts) != 2 or not all(parts):
            raise ConfigError(
                f"config: override {item!r}: must look like section.key=value "
                "(e.g. zones.beta_m=0.2)"
            )
        section, name = parts
        table = result.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"config: override {item!r}: '{section}' is not a table")
        table[name] = value
    return result


def config_to_mapping(config: Any) -> dict[str, Any]:
    """The config as plain TOML-compatible values (tuples become lists)."""
    out: dict[str, Any] = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            out[field.name] = config_to_mapping(value)
        elif isinstance(value, tuple):
            out[field.name] = list(value)
        else:
            out[field.name] = value
    return out


def dotted_keys(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """``{"section.key": value}`` of a config mapping (:func:`config_to_mapping`'s, or the
    same read back from JSON or TOML)."""
    return {
        f"{section}.{key}": value
        for section, table in mapping.items()
        for key, value in table.items()
    }


def field_docs(cls: type = ExperimentConfig) -> dict[str, str]:
    """``section.key`` -> one-line description, for help texts and the config test."""
    docs: dict[str, str] = {}
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        tp = hints[field.name]
        if dataclasses.is_dataclass(tp):
            for sub, doc in field_docs(tp).items():
                docs[f"{field.name}.{sub}"] = doc
        else:
            docs[field.name] = field.metadata.get("doc", "")
    return docs


# What ``rfqd-rt run --resume`` may change: budgets, pacing and the runtime around the
# algorithm. Every other key shapes the saved state (archive rules, model, controller,
# zones...), so a checkpoint taken under another value of it is refused.
RESUME_OVERRIDABLE_KEYS = (
    "run.evaluations", "run.duration_s", "run.speed", "run.schedule", "run.name",
    "model.device", "model.threads",
)  # fmt: skip
RESUME_OVERRIDABLE_SECTIONS = (
    "bus", "watchdog", "recording", "servos", "tracker", "navigation", "learner", "foxglove",
)  # fmt: skip


def resume_frozen_keys() -> frozenset[str]:
    """``section.key`` names a resumed run must keep as its checkpoint recorded them."""
    return frozenset(
        name
        for name in field_docs()
        if name not in RESUME_OVERRIDABLE_KEYS
        and name.split(".", 1)[0] not in RESUME_OVERRIDABLE_SECTIONS
    )
