"""An experiment file: the variants with their overrides, the seeds, the budget, the mazes
and damage cases, and where to run. Validated as ``config.toml`` is, with one-line errors,
before any cell starts.

```toml
name = "paper"
seeds = [0, 1, 2, 3]
hours = 2.0                      # each cell's simulated time budget
evaluations = 0                  # and/or its evaluation budget (0: none)
set = ["learner.compute_scale=2.0"]   # every cell's run gets these --set

[variants.rfqd-sequential]
set = ["run.variant=rfqd", "run.schedule=sequential"]
damage = true                    # also the damage cases below
[variants.random-recovery]
set = ["run.variant=random-recovery"]
matches = "rfqd-sequential"      # as many evaluations as that variant's cell of its seed

[navigation]
mazes = ["default", "u-turn", "zigzag"]   # shipped maze names, or paths
trials = 5
set = []                         # --set of the maze trials only
damage = [{ leg = 1, kind = "limp" }, { leg = 1, kind = "locked" }]

[cluster]                        # optional: SLURM workers through dask-jobqueue
kind = "slurm"
jobs = 4
options = { queue = "normal", cores = 2, memory = "8GB", walltime = "04:00:00" }
```
"""

from __future__ import annotations

import hashlib
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rfqd_rt.config import ConfigError, ExperimentConfig, RunConfig, parse_config
from rfqd_rt.config_schema import choices_of

__all__ = [
    "Cell",
    "ClusterSpec",
    "DamageCase",
    "ExperimentError",
    "ExperimentSpec",
    "NavigationSpec",
    "VariantSpec",
    "load_experiment",
    "parse_experiment",
]

MAZES = Path(__file__).resolve().parents[2] / "rfqd_rt" / "mazes"
ALGORITHMS = choices_of(RunConfig, "variant")
DAMAGE_KINDS = ("limp", "locked")
_TOP = {"name", "description", "seeds", "hours", "evaluations", "set", "variants", "navigation",
        "cluster", "threshold_qd_score"}  # fmt: skip
_VARIANT = {"set", "damage", "matches", "description"}
_NAVIGATION = {"mazes", "trials", "set", "damage"}
_CLUSTER = {"kind", "jobs", "options"}


class ExperimentError(ValueError):
    """An experiment file is not valid (one-line message naming the file and the key)."""


@dataclass(frozen=True)
class VariantSpec:
    """One variant of the experiment: ``run.variant`` and its overrides."""

    name: str
    overrides: tuple[str, ...]
    damage: bool = False  # also the navigation's damage cases
    matches: str | None = None  # as many evaluations as this variant's cell of the seed
    description: str = ""


@dataclass(frozen=True)
class DamageCase:
    leg: int
    kind: str

    @property
    def label(self) -> str:
        """The case's name in tables (the limp leg keeps its old name)."""
        return f"damaged leg {self.leg}" + ("" if self.kind == "limp" else f" ({self.kind})")


@dataclass(frozen=True)
class NavigationSpec:
    mazes: tuple[Path, ...] = ()
    trials: int = 5
    overrides: tuple[str, ...] = ()
    damage: tuple[DamageCase, ...] = ()


@dataclass(frozen=True)
class ClusterSpec:
    """Workers started through dask-jobqueue (``kind`` one of :data:`CLUSTER_KINDS`)."""

    kind: str
    jobs: int
    options: Mapping[str, Any] = field(default_factory=dict)


CLUSTER_KINDS = ("slurm", "pbs", "sge", "lsf")


@dataclass(frozen=True)
class Cell:
    """One variant and one seed: a run folder ``cells/<variant>-s<seed>/``."""

    variant: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.variant}-s{self.seed}"


@dataclass(frozen=True)
class ExperimentSpec:
    """A validated experiment file (:func:`parse_experiment`)."""

    name: str
    seeds: tuple[int, ...]
    hours: float
    evaluations: int
    overrides: tuple[str, ...]
    variants: tuple[VariantSpec, ...]
    navigation: NavigationSpec
    cluster: ClusterSpec | None = None
    threshold_qd_score: float | None = None
    description: str = ""
    text: str = ""  # the file as read: its hash names the experiment in the results

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.text.encode("utf-8")).hexdigest()[:16]

    def variant(self, name: str) -> VariantSpec:
        return next(v for v in self.variants if v.name == name)

    def cells(self, only_seeds: Sequence[int] | None = None) -> list[Cell]:
        """Every cell, matched variants after their reference's (seed by seed)."""
        seeds = [s for s in self.seeds if only_seeds is None or s in only_seeds]
        ordered = sorted(self.variants, key=lambda v: v.matches is not None)
        return [Cell(v.name, s) for v in ordered for s in seeds]

    def run_overrides(self, variant: str) -> list[str]:
        """Every ``--set`` a cell of ``variant`` runs with: the experiment's, then its own."""
        return [*self.overrides, *self.variant(variant).overrides]

    def config(self, variant: str, seed: int = 0) -> ExperimentConfig:
        return parse_config("", [*self.run_overrides(variant), f"run.seed={seed}"])


def load_experiment(path: Path) -> ExperimentSpec:
    """Read and validate the experiment file at ``path``.

    Raises:
        ExperimentError: the file is missing, unreadable or invalid (one line).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ExperimentError(f"{path}: not a text file (UTF-8)") from None
    except OSError as err:
        raise ExperimentError(f"{path}: cannot read it: {err.strerror}") from None
    return parse_experiment(text, source=str(path))


def parse_experiment(text: str, *, source: str = "experiment") -> ExperimentSpec:
    """Validate an experiment file's ``text`` (see the module's docstring)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ExperimentError(f"{source}: not valid TOML: {err}") from None
    where = _Where(source)
    where.keys(data, _TOP, "the top level")
    seeds = where.seeds(data.get("seeds", [0]))
    hours = where.number(data.get("hours", 2.0), "hours", positive=True)
    evaluations = where.integer(data.get("evaluations", 0), "evaluations")
    overrides = where.strings(data.get("set", []), "set")
    variants = where.variants(data.get("variants"), overrides)
    navigation = where.navigation(data.get("navigation", {}))
    cluster = where.cluster(data.get("cluster"))
    threshold = data.get("threshold_qd_score")
    if threshold is not None:
        threshold = where.number(threshold, "threshold_qd_score", positive=True)
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_" for c in name):
        raise ExperimentError(f"{source}: name = {name!r}: must be letters, digits, - or _")
    return ExperimentSpec(
        name=name, seeds=seeds, hours=hours, evaluations=evaluations, overrides=overrides,
        variants=variants, navigation=navigation, cluster=cluster,
        threshold_qd_score=threshold, description=str(data.get("description", "")), text=text,
    )  # fmt: skip


class _Where:
    """The checks, each failing in one line that names the file and the key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, what: str) -> ExperimentError:
        return ExperimentError(f"{self.source}: {what}")

    def keys(self, table: Any, allowed: set[str], where: str) -> None:
        if not isinstance(table, Mapping):
            raise self.fail(f"{where} must be a table")
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise self.fail(
                f"unknown key '{unknown[0]}' in {where} (allowed: {', '.join(sorted(allowed))})"
            )

    def number(self, value: Any, key: str, *, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or value != value:
            raise self.fail(f"{key} = {value!r}: must be a number")
        if positive and not 0 < value < float("inf"):
            raise self.fail(f"{key} = {value!r}: must be a finite number > 0")
        return float(value)

    def integer(self, value: Any, key: str, *, low: int = 0) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise self.fail(f"{key} = {value!r}: must be an integer >= {low}")
        return value

    def strings(self, value: Any, key: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(f"{key} = {value!r}: must be a list of strings")
        return tuple(value)

    def seeds(self, value: Any) -> tuple[int, ...]:
        if not isinstance(value, list) or not value:
            raise self.fail(f"seeds = {value!r}: must be a non-empty list of integers >= 0")
        for seed in value:
            self.integer(seed, "seeds")
        if len(set(value)) != len(value):
            raise self.fail(f"seeds = {value!r}: a seed is given twice")
        return tuple(value)

    def overrides(self, overrides: Sequence[str], key: str) -> None:
        try:
            parse_config("", list(overrides))
        except ConfigError as err:
            raise self.fail(f"{key}: {err}") from None

    def variants(self, table: Any, common: tuple[str, ...]) -> tuple[VariantSpec, ...]:
        if not isinstance(table, Mapping) or not table:
            raise self.fail("[variants] must name at least one variant ([variants.NAME])")
        self.overrides(common, "set")
        out = []
        for name, entry in table.items():
            where = f"[variants.{name}]"
            if not all(c.isalnum() or c in "-_" for c in name):
                raise self.fail(f"{where}: a variant's name must be letters, digits, - or _")
            self.keys(entry, _VARIANT, where)
            own = self.strings(entry.get("set", []), f"{where} set")
            if not any(o.partition("=")[0].strip() == "run.variant" for o in own):
                if name not in ALGORITHMS:
                    raise self.fail(
                        f"{where}: unknown variant {name!r}: name one of {', '.join(ALGORITHMS)}"
                        ", or give its set a run.variant"
                    )
                own = (f"run.variant={name}", *own)
            self.overrides([*common, *own], f"{where} set")
            damage = entry.get("damage", False)
            if not isinstance(damage, bool):
                raise self.fail(f"{where} damage = {damage!r}: must be true or false")
            matches = entry.get("matches")
            if matches is not None and (matches not in table or matches == name):
                raise self.fail(
                    f"{where} matches = {matches!r}: must be another variant of this file "
                    f"({', '.join(n for n in table if n != name)})"
                )
            out.append(VariantSpec(name, own, damage, matches, str(entry.get("description", ""))))
        for v in out:
            if v.matches is not None and next(o for o in out if o.name == v.matches).matches:
                raise self.fail(f"[variants.{v.name}] matches {v.matches}, which matches too")
        return tuple(out)

    def navigation(self, table: Any) -> NavigationSpec:
        self.keys(table, _NAVIGATION, "[navigation]")
        mazes = []
        for maze in self.strings(table.get("mazes", []), "[navigation] mazes"):
            path = Path(maze) if maze.endswith(".toml") else MAZES / f"{maze}.toml"
            if not path.is_file():
                shipped = ", ".join(sorted(p.stem for p in MAZES.glob("*.toml")))
                raise self.fail(f"[navigation] mazes: {maze!r}: no such maze (shipped: {shipped})")
            mazes.append(path)
        trials = self.integer(table.get("trials", 5), "[navigation] trials", low=1)
        overrides = self.strings(table.get("set", []), "[navigation] set")
        self.overrides(overrides, "[navigation] set")
        damage = []
        cases = table.get("damage", [])
        if not isinstance(cases, list):
            raise self.fail("[navigation] damage must be a list of { leg = N, kind = K }")
        for case in cases:
            self.keys(case, {"leg", "kind"}, "a [navigation] damage case")
            leg = case.get("leg")
            if isinstance(leg, bool) or not isinstance(leg, int) or not 1 <= leg <= 4:
                raise self.fail(f"[navigation] damage leg = {leg!r}: must be 1-4")
            kind = case.get("kind", "limp")
            if kind not in DAMAGE_KINDS:
                raise self.fail(f"[navigation] damage kind = {kind!r}: one of {DAMAGE_KINDS}")
            damage.append(DamageCase(leg, kind))
        return NavigationSpec(tuple(mazes), trials, overrides, tuple(damage))

    def cluster(self, table: Any) -> ClusterSpec | None:
        if table is None:
            return None
        self.keys(table, _CLUSTER, "[cluster]")
        kind = table.get("kind")
        if kind not in CLUSTER_KINDS:
            raise self.fail(f"[cluster] kind = {kind!r}: one of {', '.join(CLUSTER_KINDS)}")
        jobs = self.integer(table.get("jobs", 1), "[cluster] jobs", low=1)
        options = table.get("options", {})
        if not isinstance(options, Mapping):
            raise self.fail("[cluster] options must be a table (dask-jobqueue's arguments)")
        return ClusterSpec(kind, jobs, dict(options))
