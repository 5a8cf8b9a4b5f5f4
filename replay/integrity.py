"""Is a run folder whole? What a crash (or twenty) may and may not have done to it.

:func:`check_run` reads a run's folder and says, one finding per line, what does not hold:

- ``metrics.csv`` numbers its executions 0, 1, 2... with none twice, and the evaluation
  count never goes down (it grows by one per judged execution, stays on a preempted one);
- every MCAP segment is readable (a killed writer's segment up to its last whole chunk),
  and no execution is recorded twice across them;
- the checkpoint reads back, and its archive equals the archive rebuilt by judging the
  recorded executions again, in order, with the same rules (``rfqd_rt.algorithm.RFQD``):
  nothing was judged that was not recorded, and nothing recorded was lost;
- how many executions were started (their commands are in a recording) but never
  finished (no ``/episode``): at most one per crash.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from replay.checkpoint import CheckpointError, read_checkpoint
from replay.mcap_file import read_recording
from replay.run_directory import RunDirectory, read_metrics
from rfqd_rt.algorithm import RFQD, Outcome, Plan
from rfqd_rt.pose import Pose2D
from rfqd_rt.recovery import Mode

__all__ = ["RunIntegrity", "check_run"]


@dataclass
class RunIntegrity:
    """What :func:`check_run` found."""

    executions: int = 0  # rows of metrics.csv
    evaluations: int = 0  # judged executions
    segments: int = 0
    torn_segments: int = 0  # readable up to their last whole chunk
    unfinished: int = 0  # executions started (commands recorded) but never reported
    problems: list[str] = field(default_factory=list)

    @property
    def whole(self) -> bool:
        return not self.problems


def _pose(value: dict) -> Pose2D:
    return Pose2D(float(value["x_m"]), float(value["y_m"]), float(value["yaw_rad"]))


def _whole_row(row: dict[str, str | None]) -> bool:
    """A metrics row with every column, its counts whole numbers (a torn row is not)."""
    return (None not in row and all(v is not None for v in row.values())
            and str(row.get("episode", "")).isdigit()
            and str(row.get("evaluations", "")).isdigit())  # fmt: skip


def check_run(path: Path) -> RunIntegrity:
    """The findings of the module docstring for the run folder ``path``."""
    directory = RunDirectory.existing(path)
    found = RunIntegrity()
    rows = read_metrics(directory.metrics_path)
    found.executions = len(rows)
    whole = [r for r in rows if _whole_row(r)]
    if len(whole) != len(rows):
        found.problems.append(f"metrics.csv has {len(rows) - len(whole)} torn or garbled rows")
    episodes = [int(r["episode"]) for r in whole]
    if episodes != list(range(len(episodes))):
        off = next((i for i, e in enumerate(episodes) if e != i), 0)
        found.problems.append(f"metrics.csv numbers its executions {episodes[:3]}...: not 0, 1... "
                              f"(first off at row {off + 2})")  # fmt: skip
    evaluations = [int(r["evaluations"]) for r in whole]
    if any(b < a for a, b in itertools.pairwise(evaluations)):
        found.problems.append("metrics.csv: the evaluation count goes down")
    found.evaluations = evaluations[-1] if evaluations else 0
    recorded: dict[int, dict] = {}
    commanded: set[int] = set()
    for segment in directory.segments():
        found.segments += 1
        try:
            recording = read_recording(segment, attachments=False)
        except Exception as err:  # any reader failure is the finding
            found.problems.append(f"{segment.name} is not readable: {err}")
            continue
        found.torn_segments += 0 if recording.complete else 1
        if recording.damaged:
            found.problems.append(f"{segment.name} is damaged: {recording.problem}")
        for message in recording.messages:
            topic = message.key.rsplit("/", 1)[-1]
            if topic == "episode":
                episode = json.loads(message.data)
                if episode["index"] in recorded:
                    found.problems.append(f"execution {episode['index']} recorded twice")
                recorded[episode["index"]] = episode
            elif topic == "command":
                commanded.add(json.loads(message.data)["episode"])
    found.unfinished = len(commanded - set(recorded))
    if recorded and set(recorded) != set(episodes):
        missing = sorted(set(episodes) - set(recorded))[:5]
        extra = sorted(set(recorded) - set(episodes))[:5]
        found.problems.append(
            f"recordings and metrics.csv disagree (not recorded: {missing}, not in the "
            f"metrics: {extra})"
        )
    if found.segments:  # without a recording there is nothing to judge again
        _check_archive(directory, recorded, found)
    return found


def _check_archive(directory: RunDirectory, recorded: dict[int, dict], found: RunIntegrity) -> None:
    config = directory.recorded_config()
    try:
        saved = read_checkpoint(directory.checkpoint_path, config).algorithm
    except CheckpointError as err:
        found.problems.append(f"the checkpoint does not read back: {err}")
        return
    replayed = RFQD(config, variant=saved.name)
    for index in sorted(recorded):
        e = recorded[index]
        if e["outcome"] != "completed":
            continue
        turn = _pose(e["end"]).relative_to(_pose(e["start"])).yaw_rad
        plan = Plan(
            genotype=np.array(e["genotype"]), mode=Mode(e["mode"]), reason=e["reason"],
            archive_id=e.get("archive_id"),
        )  # fmt: skip
        outcome = Outcome(
            fitness=float(e["fitness"]), descriptor=np.array(e["descriptor_m"]),
            heading_change_rad=turn,
        )  # fmt: skip
        replayed.tell(plan, outcome)
    a, b = saved.archive.state(), replayed.archive.state()
    same = all(
        np.array_equal(a[k], b[k]) if isinstance(a[k], np.ndarray) else a[k] == b[k] for k in a
    )
    if not same or saved.evaluations != replayed.evaluations:
        found.problems.append(
            f"the checkpoint's archive ({len(saved.archive)} elites, {saved.evaluations} "
            f"evaluations) is not the recorded executions judged again "
            f"({len(replayed.archive)} elites, {replayed.evaluations} evaluations)"
        )
