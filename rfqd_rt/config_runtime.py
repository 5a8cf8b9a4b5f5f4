"""The runtime's configuration: what to run and for how long, the estimator, the bus, the
watchdog, recording, the learner node and the Foxglove view."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from rfqd_rt.config_schema import ConfigError, key

__all__ = [
    "BusConfig",
    "EstimatorConfig",
    "FoxgloveConfig",
    "LearnerConfig",
    "RecordingConfig",
    "RobotKind",
    "RouterConfig",
    "RunConfig",
    "Variant",
    "WatchdogConfig",
    "is_bus_name",
]


def is_bus_name(name: str) -> bool:
    """True for a name that may stand in a bus key, ``rfqd/<name>/``: non-empty letters,
    digits, - or _ (a robot's ``run.name``, a fleet's name)."""
    return bool(name) and all(c.isalnum() or c in "-_" for c in name)


# The variants of the paper's section 4 (and random controllers): named here once; the CLI's
# --variant choices and rfqd_rt.algorithm.VARIANTS follow this list.
Variant = Literal["rfqd", "no-da", "no-recovery", "map-elites", "random", "random-recovery"]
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
        "rfqd",
        "the algorithm: rfqd, an ablation (no-da, no-recovery, map-elites) or random controllers",
    )
    seed: int = key(0, "seed of every random generator of the run", ge=0)
    evaluations: int = key(0, "stop after this many real evaluations (0: no limit)", ge=0)
    duration_s: float = key(0.0, "stop after this much run time in seconds (0: no limit)", ge=0)
    speed: float = key(
        1.0, "simulated seconds per wall second (inf: as fast as possible)", gt=0, infinite=True
    )
    schedule: Literal["concurrent", "sequential"] = key(
        "concurrent",
        "concurrent: learn while the robot walks; sequential: the robot stands while it learns",
    )

    def __post_init__(self) -> None:
        if not is_bus_name(self.name):
            raise ConfigError(
                f"config: run.name = {self.name!r}: must be non-empty letters, digits, - or _"
            )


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
        "drop and count a JSON message from another session larger than this (bytes)",
        ge=1000,
    )
    max_backlog_bytes: int = key(
        256_000_000,
        "drop and count payloads from other sessions while this much waits (bytes)",
        ge=1_000_000,
    )
    tls_root_ca_certificate: str = key(
        "",
        "TLS: the CA certificate (PEM path) peers chain to; set it for tls/ endpoints ('': none)",
    )
    tls_certificate: str = key(
        "", "TLS: this process's certificate (PEM path; its CN is its access-control identity)"
    )
    tls_private_key: str = key("", "TLS: this process's private key (PEM path, PKCS#8)")
    tls_mutual: bool = key(
        True, "TLS: both sides present a certificate (a router refuses clients without one)"
    )

    def __post_init__(self) -> None:
        if self.mode == "client" and self.listen:
            raise ConfigError(
                f"config: bus.listen = {list(self.listen)}: a client listens nowhere; set "
                "bus.listen = [] and bus.connect to the router's endpoints"
            )
        if self.mode == "client" and not self.connect:
            raise ConfigError(
                "config: bus.connect = []: a client needs the router's endpoints "
                "(e.g. bus.connect = ['tcp/127.0.0.1:7447'])"
            )
        if bool(self.tls_certificate) != bool(self.tls_private_key):
            raise ConfigError(
                "config: bus.tls_certificate and bus.tls_private_key: give both or neither"
            )
        if self.tls_certificate and not self.tls_root_ca_certificate:
            raise ConfigError(
                "config: bus.tls_root_ca_certificate = '': a certificate needs the CA that "
                "signed the others (set bus.tls_root_ca_certificate)"
            )
        uses_tls = any(e.startswith("tls/") for e in (*self.listen, *self.connect))
        if uses_tls and not self.tls_root_ca_certificate:
            raise ConfigError(
                "config: bus: a tls/ endpoint needs bus.tls_root_ca_certificate (and, for "
                "mutual TLS, bus.tls_certificate and bus.tls_private_key)"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class RouterConfig:
    """``rfqd-rt router``: zenoh's own router, for daemons, learners and monitors as clients."""

    listen: tuple[str, ...] = key(
        ("tcp/127.0.0.1:7447",), "endpoints the router listens on (tls/HOST:PORT with [bus] TLS)"
    )
    access_control: str = key(
        "",
        "path of a JSON5 file with zenoh's access_control object ('': everyone may do everything)",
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
        "after a stop: halt until `continue`, end the run, or auto (end in sim, halt on hardware)",
    )
    status_period_s: float = key(1.0, "period of the /status heartbeat (s)", gt=0)
    max_coast_s: float = key(
        0.05,
        "do not act on a state the estimator predicted this long past its last accepted frame (s)",
        gt=0,
    )
    tip_tiers: tuple[tuple[float, float], ...] = key(
        ((0.5, 0.4), (0.35, 0.1)),
        "tipping: [tilt above (rad), reaches robot.fall_tilt_rad within (s)] per tier ([]: off)",
        gt=0,
        decision="tip-tiers",
    )
    tip_crouch_s: float = key(
        0.5,
        "after a tipping stop, crouch this long before standing (s; 0: stand at once)",
        ge=0,
        le=5,
        decision="tip-crouch",
    )
    tip_crouch_elbow_rad: float = key(
        -0.785,
        "the crouch's elbow angle (rad; wrists opposite): -0.785 lowers the body to 4.6 cm",
        ge=-0.7854,
        le=0,
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class LearnerConfig:
    """The learner node: where training and imagination run, and what they cost in simulation."""

    mode: Literal["local", "remote"] = key(
        "local",
        "local: the daemon spawns its learner; remote: one already on the bus (rfqd-rt learner)",
    )
    cost: Literal["modelled", "measured", "wall"] = key(
        "modelled",
        "a job's simulated cost: modelled (reproducible) or measured; wall: as on hardware",
    )
    compute_scale: float = key(
        1.0,
        "simulated cost = cost x this: > 1 a slower robot computer, < 1 a faster one",
        gt=0,
        decision="compute-scale",
    )
    train_s_per_sample_epoch: float = key(
        1.0e-4,
        "modelled training time per transition, image and epoch (s; rfqd-rt calibrate)",
        gt=0,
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
        "wait this long (wall s) for the learner to come up and answer a sync (doubling, to 16x)",
        gt=0,
    )
    fallback_candidates: int = key(
        256, "imagined candidates the daemon keeps to select from if the learner is lost", ge=0
    )
    key_file: str = key(
        "", "remote: the learner's shared key file (rfqd-rt learner --key-file); '': none"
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
    # model (~5 MB each, 70 an hour); these defaults keep an hour at 91 MB, 111 MB with the
    # Foxglove channels (bench/perf/recording.py).
    rates: tuple[str, ...] = key(
        ("mocap=25", "state=25", "joints=10", "command=10"),
        "most messages per second recorded of a stream, as 'topic=hz' (the bus is not thinned)",
    )
    weights_every: int = key(
        20,
        "record the model weights of every N-th version (the checkpoint keeps the latest)",
        ge=1,
    )
    foxglove: bool = key(
        True,
        "also record the Foxglove-schema channels, so Foxglove draws the robot from run.mcap",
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
