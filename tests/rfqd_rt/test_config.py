"""rfqd_rt.config: the shipped file, typed loading, one-line errors, overrides."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib

import pytest

from rfqd_rt.config import (
    ADDED_KEYS,
    ConfigError,
    ExperimentConfig,
    annotated_config,
    config_from_mapping,
    config_to_mapping,
    configuration_reference,
    dotted_keys,
    field_docs,
    parse_config,
    parse_recorded_config,
    resume_frozen_keys,
)
from rfqd_rt.config_schema import DOC_LIMIT, field_decisions
from tests.helpers import DATA, ROOT

SHIPPED = ROOT / "config.toml"


def test_shipped_config_equals_the_defaults() -> None:
    assert parse_config(SHIPPED.read_text()) == ExperimentConfig()


def test_shipped_config_lists_every_key_with_a_comment() -> None:
    text = SHIPPED.read_text()
    mapping = tomllib.loads(text)
    listed = {f"{section}.{name}" for section, table in mapping.items() for name in table}
    assert listed == set(field_docs())
    for line in text.splitlines():
        if re.match(r"^\w+\s*=", line):
            assert "#" in line, f"no comment on: {line}"


def test_the_shipped_config_is_the_generated_one() -> None:
    """config.toml is `rfqd-rt config --annotated`: each key's doc is written once."""
    assert SHIPPED.read_text(encoding="utf-8") == annotated_config()


def test_the_configuration_reference_is_the_generated_one() -> None:
    reference = ROOT / "docs" / "configuration.md"
    assert reference.read_text(encoding="utf-8") == configuration_reference()


def test_every_key_has_a_one_line_doc_and_its_decision_record_exists() -> None:
    too_long = {k: len(d) for k, d in field_docs().items() if len(d) > DOC_LIMIT or not d}
    assert too_long == {}
    assert [k for k, d in field_docs().items() if "\n" in d or re.search(r"20\d\d-\d\d", d)] == []
    missing = {
        k: slug
        for k, slug in field_decisions(ExperimentConfig).items()
        if not (ROOT / "docs" / "decisions" / f"{slug}.md").is_file()
    }
    assert missing == {}


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("watchdog.tip_horizon_s=0.25", "watchdog.tip_tiers"),
        ("navigation.censor_collisions=false", "navigation.collision_learning"),
    ],
)
def test_a_replaced_key_is_refused_in_one_line_naming_its_replacement(old: str, new: str) -> None:
    with pytest.raises(ConfigError, match=f"{old.split('=')[0]} was replaced by {new}"):
        parse_config("", [old])


def test_a_recorded_config_with_replaced_keys_reads_as_it_ran() -> None:
    recorded = """
[watchdog]
tip_min_tilt_rad = 0.45
tip_horizon_s = 0.25
tip_fast_horizon_s = 0.0
[navigation]
learn_from_collisions = true
censor_collisions = false
"""
    config = parse_recorded_config(recorded)
    assert config.watchdog.tip_tiers == ((0.45, 0.25),)  # the fast tier was off
    assert config.navigation.collision_learning == "observed"
    ignored = parse_recorded_config("[navigation]\nlearn_from_collisions = false\n")
    assert ignored.navigation.collision_learning == "ignored"
    assert parse_recorded_config("").watchdog.tip_tiers == ExperimentConfig().watchdog.tip_tiers


def test_infinity_is_refused_where_a_finite_number_is_meant() -> None:
    with pytest.raises(ConfigError, match=r"controller.execution_s = inf: must be a finite number"):
        parse_config("", ["controller.execution_s=inf"])
    with pytest.raises(ConfigError, match="must be a finite number"):
        parse_config("", ["watchdog.tip_tiers=[[0.5, inf]]"])
    assert math.isinf(parse_config("", ["run.speed=inf"]).run.speed)


def test_paper_values() -> None:
    c = ExperimentConfig()
    assert (c.zones.exploration_radius_m, c.zones.recovery_radius_m, c.zones.beta_m) == (
        0.5,
        0.75,
        0.3,
    )
    assert c.recovery.alpha == 0.8
    assert c.controller.execution_s == 5.0
    assert c.qd.initial_random == 10
    assert (c.model.members, c.model.hidden_layers, c.model.hidden_units) == (4, 2, 500)
    assert c.model.retrain_every == 10
    assert (c.variation.sigma_iso, c.variation.sigma_line) == (0.01, 0.2)
    assert (c.archive.k, c.archive.eps) == (15, 0.1)


def test_config_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        ExperimentConfig().zones.beta_m = 0.1  # type: ignore[misc]


def test_missing_keys_take_defaults() -> None:
    assert parse_config("[zones]\nbeta_m = 0.2\n").zones.beta_m == 0.2
    assert parse_config("").run.seed == 0


def test_a_recorded_config_without_an_added_key_takes_its_value_from_before() -> None:
    assert set(ADDED_KEYS) <= set(field_docs())
    recorded = dotted_keys(config_to_mapping(parse_recorded_config("")))
    assert {k: recorded[k] for k in ADDED_KEYS} == dict(ADDED_KEYS)
    # A recorded config that names the key keeps it; an override still applies.
    assert parse_recorded_config("[model]\nmirror_augment = true\n").model.mirror_augment
    assert parse_recorded_config("", ["model.mirror_augment=true"]).model.mirror_augment


def test_every_key_added_since_a_recorded_run_is_registered_with_its_value_from_before() -> None:
    # A resume-frozen key added without an ADDED_KEYS entry makes every run recorded before
    # it refuse --resume and navigate ("checkpoint ... was taken under another
    # configuration"), as imagination.tip_risk_share did to the runs of the paper's table.
    # The fixture is the config.toml of a 2-hour cell recorded on 2026-12-21.
    recorded_toml = DATA / "recorded-config-2026-12-21.toml"
    recorded = dotted_keys(tomllib.loads(recorded_toml.read_text(encoding="utf-8")))
    unregistered = sorted(resume_frozen_keys() - set(recorded) - set(ADDED_KEYS))
    assert unregistered == [], "add them to rfqd_rt.config.ADDED_KEYS"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[zones]\nradius = 1.0\n", r"unknown key 'zones.radius' in \[zones\] \(allowed: "),
        ("[zonez]\nbeta_m = 1.0\n", r"unknown key 'zonez' in the top level \(allowed: run, "),
        ('[zones]\nbeta_m = "wide"\n', r"zones.beta_m = 'wide': must be a number"),
        ("[run]\nseed = 1.5\n", r"run.seed = 1.5: must be an integer"),
        ("[run]\nseed = true\n", r"run.seed = True: must be an integer"),
        ("[bus]\nmulticast_scouting = 1\n", r"bus.multicast_scouting = 1: must be true or false"),
        ("[run]\nseed = -1\n", r"run.seed = -1: must be >= 0"),
        ("[zones]\nexploration_radius_m = 0.0\n", r"must be > 0"),
        ("[recovery]\nalpha = 1.5\n", r"recovery.alpha = 1.5: must be >= 0 and <= 1"),
        ('[run]\nvariant = "best"\n', r"run.variant = 'best': must be one of 'rfqd', 'no-da'"),
        ('[bus]\nlisten = "tcp/1.2.3.4:1"\n', r"bus.listen = 'tcp/1.2.3.4:1': must be a list"),
        ("zones = 3\n", r"zones = 3: must be a table \[zones\]"),
        ("[zones]\nrecovery_radius_m = 0.4\n", r"recovery_radius_m = 0.4: must be > zones.expl"),
        ("[zones]\nbeta_m = 0.6\n", r"zones.beta_m = 0.6: must be < zones.exploration_radius_m"),
        ("[run]\nname = 'a b'\n", r"run.name = 'a b': must be non-empty letters"),
        ("[sim]\nphysics_hz = nan\n", r"sim.physics_hz = nan: must be a number"),
        ("[robot]\ncontrol_hz = 500.0\n", r"robot.control_hz = 500.0: must be <= sim.physics"),
        ("[zones\n", r"config: not valid TOML"),
    ],
)
def test_bad_values_fail_with_one_line(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        parse_config(text)
    assert "\n" not in str(info.value)


def test_int_is_accepted_where_a_float_is_expected() -> None:
    config = parse_config("[zones]\nrecovery_radius_m = 1\n")
    assert config.zones.recovery_radius_m == 1.0
    assert isinstance(config.zones.recovery_radius_m, float)


def test_speed_may_be_infinite() -> None:
    assert math.isinf(parse_config("[run]\nspeed = inf\n").run.speed)


def test_overrides_as_strings_and_pairs() -> None:
    config = parse_config(
        "[zones]\nbeta_m = 0.2\n", ["zones.beta_m=0.25", "run.variant=random", ("run.seed", 7)]
    )
    assert config.zones.beta_m == 0.25
    assert config.run.seed == 7
    assert parse_config("", ['bus.connect=["tcp/127.0.0.1:7447"]']).bus.connect == (
        "tcp/127.0.0.1:7447",
    )


@pytest.mark.parametrize("override", ["beta_m=0.2", "zones.beta_m", "a.b.c=1", ".x=1"])
def test_malformed_override(override: str) -> None:
    with pytest.raises(ConfigError, match=r"must look like section\.key=value"):
        parse_config("", [override])


def test_override_of_unknown_key_is_an_error() -> None:
    with pytest.raises(ConfigError, match=r"unknown key 'zones\.bta_m'"):
        parse_config("", ["zones.bta_m=0.2"])


def test_round_trip_through_a_mapping() -> None:
    config = parse_config("", ["run.seed=3", "bus.connect=['tcp/127.0.0.1:1']"])
    assert config_from_mapping(config_to_mapping(config)) == config
