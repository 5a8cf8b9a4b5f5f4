"""Typed, validated experiment configuration: one frozen dataclass per TOML table.

The sections are declared by layer, each field with :func:`~rfqd_rt.config_schema.key`
(its allowed range and a one-line description): the algorithm's in
:mod:`rfqd_rt.config_algorithm`, the runtime's in :mod:`rfqd_rt.config_runtime`, the
world's (robot, simulation, mocap, servos, tracker) in :mod:`rfqd_rt.config_hardware`, and
the machinery that loads and checks them in :mod:`rfqd_rt.config_schema`. This module puts
them together (:class:`ExperimentConfig`, one attribute per table), parses TOML text, and
says which keys a resume may change. The defaults are the paper values and are restated,
with the same comments, in the shipped ``config.toml`` (a test keeps the two equal).

Everything here is pure: it parses TOML *text* and mappings; reading files is the caller's.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Collection, Mapping, Sequence
from types import MappingProxyType
from typing import Any

from rfqd_rt import config_schema
from rfqd_rt.config_algorithm import (
    ArchiveConfig,
    ControllerConfig,
    ImaginationConfig,
    ModelConfig,
    NavigationConfig,
    QDConfig,
    RecoveryConfig,
    VariationConfig,
    ZonesConfig,
)
from rfqd_rt.config_hardware import (
    QUTEE_SERVO_IDS,
    MocapConfig,
    RobotConfig,
    ServosConfig,
    SimConfig,
    TrackerConfig,
)
from rfqd_rt.config_runtime import (
    BusConfig,
    EstimatorConfig,
    FoxgloveConfig,
    LearnerConfig,
    RecordingConfig,
    RobotKind,
    RouterConfig,
    RunConfig,
    Variant,
    WatchdogConfig,
)
from rfqd_rt.config_schema import (
    ConfigError,
    Override,
    apply_overrides,
    config_to_mapping,
    dotted_keys,
    key,
)

__all__ = [
    "ADDED_KEYS",
    "QUTEE_SERVO_IDS",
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
    "Override",
    "QDConfig",
    "RecordingConfig",
    "RecoveryConfig",
    "RobotConfig",
    "RobotKind",
    "RouterConfig",
    "RunConfig",
    "ServosConfig",
    "SimConfig",
    "TrackerConfig",
    "Variant",
    "VariationConfig",
    "WatchdogConfig",
    "ZonesConfig",
    "added_keys_missing",
    "apply_overrides",
    "config_from_mapping",
    "config_to_mapping",
    "dotted_keys",
    "field_docs",
    "key",
    "parse_config",
    "parse_recorded_config",
    "resume_frozen_keys",
]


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
    router: RouterConfig = dataclasses.field(default_factory=RouterConfig)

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


def config_from_mapping(
    mapping: Mapping[str, Any], cls: type = ExperimentConfig, prefix: str = ""
) -> Any:
    """Build and validate ``cls`` (the whole experiment by default) from a mapping."""
    return config_schema.config_from_mapping(mapping, cls, prefix)


def field_docs(cls: type = ExperimentConfig) -> dict[str, str]:
    """``section.key`` -> one-line description, for help texts and the config test."""
    return config_schema.field_docs(cls)


def parse_config(text: str, overrides: Sequence[Override] = (), *, source: str = "config") -> Any:
    """Parse TOML text, apply overrides (``"section.key=value"`` strings or
    ``("section.key", value)`` pairs) and validate the result."""
    return config_from_mapping(apply_overrides(_load_toml(text, source), overrides))


def _load_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None


# Keys added after runs were recorded, with the value that reproduces the rfqd-rt before
# them: what a recorded config or checkpoint that does not name such a key ran with (its
# default now may differ: model.mirror_augment was added off and turned on later).
ADDED_KEYS: Mapping[str, object] = MappingProxyType(
    {
        "model.mirror_augment": False,
        "model.turn_augment": False,
        "model.images_per_epoch": 0,
        # Before the calibration existed every pick's stated uncertainty was the raw spread.
        "imagination.calibration_window": 0,
        "imagination.calibration_min_picks": 10,
        # Before the ramp every execution jumped to its controller's first targets.
        "controller.ramp_s": 0.0,
        # Before the tip-risk rule no candidate was withheld for its neighbours' tipping.
        "imagination.tip_risk_share": 0.0,
        "imagination.tip_risk_neighbours": 10,
        # Before it, recovery chose its elites by their displacement alone.
        "recovery.avoid_tipping": False,
        # Before 2026-12-23 a recovery no elite could make went to a new controller at once.
        "recovery.symmetric_images": False,
    }
)


def added_keys_missing(named: Collection[str]) -> dict[str, object]:
    """The keys of :data:`ADDED_KEYS` not among the dotted ``named``, at their values from
    before they existed: what a recorded config or checkpoint naming ``named`` ran with."""
    return {k: v for k, v in ADDED_KEYS.items() if k not in named}


def parse_recorded_config(
    text: str, overrides: Sequence[Override] = (), *, source: str = "config"
) -> Any:
    """:func:`parse_config` for a config a run recorded: a key of :data:`ADDED_KEYS` it does
    not name takes the value it ran with, not today's default."""
    mapping = _load_toml(text, source)
    missing = added_keys_missing(dotted_keys(mapping)).items()
    return config_from_mapping(apply_overrides(mapping, [*missing, *overrides]))


RESUME_OVERRIDABLE_KEYS = (
    "run.evaluations", "run.duration_s", "run.speed", "run.schedule", "run.name",
    "model.device", "model.threads",
)  # fmt: skip
RESUME_OVERRIDABLE_SECTIONS = (
    "bus", "watchdog", "recording", "servos", "tracker", "navigation", "learner", "foxglove",
    "router",
)  # fmt: skip


def resume_frozen_keys() -> frozenset[str]:
    """``section.key`` names a resumed run must keep as its checkpoint recorded them."""
    return frozenset(
        name
        for name in field_docs()
        if name not in RESUME_OVERRIDABLE_KEYS
        and name.split(".", 1)[0] not in RESUME_OVERRIDABLE_SECTIONS
    )
