"""A run's repertoire for navigation: its final archive as controllers with outcomes, the
body paths and tilts its recording holds, and a fleet's archives judged into one."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from replay.checkpoint import read_checkpoint
from replay.controller_paths import ControllerPaths, recorded_paths
from replay.run_directory import RunDirectory
from rfqd_rt.archive import UnstructuredArchive
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.rte import outcome_vector

__all__ = ["Repertoire", "fleet_archive", "load_repertoire", "run_folders"]


@dataclass(frozen=True)
class Repertoire:
    """A run's final archive as controllers with outcomes (descriptor and turn)."""

    genotypes: np.ndarray  # (n, 24)
    descriptors: np.ndarray  # (n, 2): displacement in the start frame (m)
    turns_rad: np.ndarray  # (n,)
    source: str
    # (n, k, 2) body paths in the start frame as the run recorded them, NaN rows where it
    # did not (replay.controller_paths); None: not read (navigation.move_check = "line").
    paths_m: np.ndarray | None = None
    # (n,) the largest tilt of each controller's recorded completed executions (rad), NaN
    # where none; None: not read (replay.controller_paths).
    max_tilt_rad: np.ndarray | None = None

    @classmethod
    def from_archive(cls, archive: UnstructuredArchive, source: str) -> Repertoire:
        if len(archive) == 0:
            raise ValueError(f"{source}: the archive is empty: nothing to navigate with")
        turns = archive.extras[:, 0] if archive.extra_dim else np.zeros(len(archive))
        return cls(archive.genotypes.copy(), archive.descriptors.copy(), turns.copy(), source)

    def __len__(self) -> int:
        return len(self.genotypes)

    def subset(self, n: int, rng: np.random.Generator) -> Repertoire:
        """``n`` controllers drawn uniformly without replacement (to compare repertoires of
        the same size)."""
        if not 1 <= n <= len(self):
            raise ValueError(
                f"controllers = {n}: the repertoire has {len(self)} (need 1-{len(self)})"
            )
        keep = np.sort(rng.choice(len(self), size=n, replace=False))
        paths, tilts = self.paths_m, self.max_tilt_rad
        return Repertoire(self.genotypes[keep], self.descriptors[keep], self.turns_rad[keep],
                          f"{self.source} ({n} of {len(self)})",
                          None if paths is None else paths[keep],
                          None if tilts is None else tilts[keep])  # fmt: skip

    def with_recorded_paths(self, run_path: Path) -> tuple[Repertoire, ControllerPaths]:
        """This repertoire with the body paths and largest tilts its run (or every robot of
        its fleet) recorded, and what was found."""
        recordings = [p for f in run_folders(Path(run_path))
                      for p in RunDirectory.existing(f).segments()]  # fmt: skip
        found = recorded_paths(recordings, self.genotypes)
        return dataclasses.replace(
            self, paths_m=found.paths_m, max_tilt_rad=found.max_tilt_rad
        ), found

    def near_tipping(self, max_tilt_rad: float) -> np.ndarray:
        """(n,) bool: the controllers whose recorded tilt passed ``max_tilt_rad`` (none
        when it is 0 or nothing was read; a controller never recorded is not)."""
        if max_tilt_rad <= 0 or self.max_tilt_rad is None:
            return np.zeros(len(self), dtype=bool)
        return np.nan_to_num(self.max_tilt_rad, nan=0.0) > max_tilt_rad

    def left_out(self, max_tilt_rad: float) -> np.ndarray:
        """(n,) bool: the controllers a trial does not offer for ``max_tilt_rad``: those
        :meth:`near_tipping`, unless that is all of them (then none)."""
        near = self.near_tipping(max_tilt_rad)
        return np.zeros_like(near) if near.all() else near

    def outcomes(self) -> np.ndarray:
        pairs = zip(self.descriptors, self.turns_rad, strict=True)
        return np.stack([outcome_vector(d[0], d[1], t) for d, t in pairs])


def _is_fleet(path: Path) -> bool:
    from scheduler.fleet.launch import PLAN_FILE

    return (Path(path) / PLAN_FILE).is_file()


def run_folders(path: Path) -> list[Path]:
    """The run folders behind a navigation's ``path``: each robot's for a fleet's folder
    (``rfqd-rt fleet``), else the run's own."""
    if not _is_fleet(path):
        return [Path(path)]
    from scheduler.fleet.launch import FleetPlan

    return [Path(path) / robot for robot in FleetPlan.load(Path(path)).robot_names]


def load_repertoire(path: Path) -> tuple[Repertoire, ExperimentConfig]:
    """The archive of the run at ``path`` (from its checkpoint) and the run's config; for a
    fleet's folder (``rfqd-rt fleet``), the fleet's repertoire (:func:`fleet_archive`)."""
    if _is_fleet(path):
        archive, config, name = fleet_archive(Path(path))
        return Repertoire.from_archive(archive, f"fleet {name}"), config
    archive, config, run_id = _run_archive(Path(path))
    return Repertoire.from_archive(archive, run_id), config


def _run_archive(path: Path) -> tuple[UnstructuredArchive, ExperimentConfig, str]:
    directory = RunDirectory.existing(path)
    config = directory.recorded_config()
    checkpoint = read_checkpoint(directory.checkpoint_path, config)
    return checkpoint.algorithm.archive, config, directory.run_id


def fleet_archive(path: Path) -> tuple[UnstructuredArchive, ExperimentConfig, str]:
    """A fleet's repertoire: every robot's archive (its last checkpoint) judged into one,
    robot after robot, oldest entry first, by the archive's own rules, as the fleet's
    learner rebuilds its shared archive when it restarts; with the first robot's config.

    Raises:
        FileNotFoundError: a robot of the fleet has no run folder or checkpoint.
    """
    from rfqd_rt.archive_replica import ArchiveDelta
    from rfqd_rt.qd import REAL_EXTRAS, make_archive
    from scheduler.fleet.launch import FleetPlan
    from scheduler.learner.core import judge_into

    plan = FleetPlan.load(path)
    merged: UnstructuredArchive | None = None
    config: ExperimentConfig | None = None
    for folder in run_folders(path):
        archive, robot_config, _ = _run_archive(folder)
        if merged is None:
            merged, config = make_archive(robot_config, REAL_EXTRAS), robot_config
        oldest_first = np.argsort(archive.ids, kind="stable")
        judge_into(merged, ArchiveDelta.of_entries(archive, oldest_first))
    assert merged is not None
    assert config is not None
    return merged, config, plan.name
