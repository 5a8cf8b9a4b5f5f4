"""Typed, validated experiment configuration: one frozen dataclass per TOML table.

The sections are declared by layer, each field with :func:`~rfqd_rt.config_schema.key`
(its allowed range and a one-line description): the algorithm's in
:mod:`rfqd_rt.config_algorithm`, the runtime's in :mod:`rfqd_rt.config_runtime`, the
world's (robot, simulation, mocap, servos, tracker) in :mod:`rfqd_rt.config_hardware`, and
the machinery that loads and checks them in :mod:`rfqd_rt.config_schema`. This module puts
them together (:class:`ExperimentConfig`, one attribute per table), parses TOML text, and
says which keys a resume may change. The defaults are the paper values and are restated,
in the shipped ``config.toml``, which is generated from them (:func:`annotated_config`).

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
    "CONFIG_HEADER",
    "QUTEE_SERVO_IDS",
    "RENAMED_KEYS",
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
    "annotated_config",
    "apply_overrides",
    "config_from_mapping",
    "config_to_mapping",
    "configuration_reference",
    "dotted_keys",
    "field_docs",
    "key",
    "migrate_renamed_keys",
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
    ``("section.key", value)`` pairs) and validate the result. A key that was replaced
    (:data:`RENAMED_KEYS`) is refused in one line naming its replacement."""
    return _checked(apply_overrides(_load_toml(text, source), overrides))


def _checked(mapping: Mapping[str, Any]) -> Any:
    for old in dotted_keys(mapping) if _is_sectioned(mapping) else ():
        if old in RENAMED_KEYS:
            raise ConfigError(
                f"config: {old} was replaced by {RENAMED_KEYS[old]} "
                "(docs/configuration.md; old run folders are read with their old keys)"
            )
    return config_from_mapping(mapping)


def _is_sectioned(mapping: Mapping[str, Any]) -> bool:
    return all(isinstance(v, Mapping) for v in mapping.values())


# Keys replaced by another, and the key that replaced them. A recorded run's config that
# names the old ones is read through migrate_renamed_keys, so it resumes as it ran.
RENAMED_KEYS: Mapping[str, str] = MappingProxyType(
    {
        "watchdog.tip_min_tilt_rad": "watchdog.tip_tiers",
        "watchdog.tip_horizon_s": "watchdog.tip_tiers",
        "watchdog.tip_fast_tilt_rad": "watchdog.tip_tiers",
        "watchdog.tip_fast_horizon_s": "watchdog.tip_tiers",
        "navigation.learn_from_collisions": "navigation.collision_learning",
        "navigation.censor_collisions": "navigation.collision_learning",
    }
)


def migrate_renamed_keys(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """``mapping`` with the keys of :data:`RENAMED_KEYS` turned into their replacements, at
    the values they meant (a missing old key takes its default of the time)."""
    out = {k: dict(v) if isinstance(v, Mapping) else v for k, v in mapping.items()}
    watchdog = out.get("watchdog")
    old_tip = ("tip_min_tilt_rad", "tip_horizon_s", "tip_fast_tilt_rad", "tip_fast_horizon_s")
    if isinstance(watchdog, dict) and any(k in watchdog for k in old_tip):
        slow = (watchdog.pop("tip_min_tilt_rad", 0.5), watchdog.pop("tip_horizon_s", 0.4))
        fast = (watchdog.pop("tip_fast_tilt_rad", 0.35), watchdog.pop("tip_fast_horizon_s", 0.1))
        # a tier with horizon 0 was off
        watchdog["tip_tiers"] = [list(tier) for tier in (slow, fast) if tier[1] > 0]
    navigation = out.get("navigation")
    if isinstance(navigation, dict) and (
        "learn_from_collisions" in navigation or "censor_collisions" in navigation
    ):
        learn = navigation.pop("learn_from_collisions", True)
        censor = navigation.pop("censor_collisions", True)
        navigation["collision_learning"] = (
            "ignored" if not learn else "censored" if censor else "observed"
        )
    return out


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
    mapping = migrate_renamed_keys(_load_toml(text, source))
    missing = added_keys_missing(dotted_keys(mapping)).items()
    return _checked(apply_overrides(mapping, [*missing, *overrides]))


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


CONFIG_HEADER = (
    "rfqd-rt experiment configuration: every key at its default, with what it means.",
    "Generated by `rfqd-rt config --annotated` (docs/configuration.md has ranges and reasons).",
    "Override one key from the command line with --set section.key=value.",
)
REFERENCE_INTRO = """# Configuration

Every key of `config.toml`, by section: its default, what it allows and what it means; a
default chosen by measurement links its decision record. A key missing from a file takes
its default; an unknown key, a value of the wrong type or out of range stops the command at
start with one line naming the key, the value and what is allowed (exit status 2).
`--set SECTION.KEY=VALUE` overrides one key (the value in TOML syntax). A resumed run may
change only some keys ([runs on disk](runs.md)).

This page is generated: `rfqd-rt config --reference > docs/configuration.md`, and
`config.toml` is `rfqd-rt config --annotated`; a test keeps both equal to the keys'
declarations in `rfqd_rt/config_*.py`.
"""


def annotated_config() -> str:
    """The shipped ``config.toml``: every key at its default with its one-line doc."""
    return config_schema.annotated_toml(ExperimentConfig, CONFIG_HEADER)


def configuration_reference() -> str:
    """``docs/configuration.md``: every key with its default, range, doc and decision."""
    return config_schema.reference_markdown(ExperimentConfig, REFERENCE_INTRO, "decisions")
