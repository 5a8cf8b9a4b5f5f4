"""What a run recorded of each controller's executions: its body path and largest tilt.

A controller's end point (its descriptor) says where an execution ends, not how it gets
there: the body sways and curves on the way. :func:`recorded_paths` reads a run's
recordings (``run.mcap`` and its resumed segments) and gives, for each genotype asked for,
the body path of the last completed execution of that genotype, in the frame of that
execution's start pose, as :data:`PATH_POINTS` points equally spaced in time (the start
left out, the end last): what :func:`rfqd_rt.rte.choose_action` checks a move along.

It also gives the largest body tilt the estimator measured in any completed execution of
each genotype: how near the robot came to tipping. A controller that came near once tips it
more often later: in the mazes, the 25-49 % of a 2-hour repertoire's walked controllers
whose recorded tilt passed 0.4 rad made 87-91 % of its tipping stops (seeds 0 and 2,
2026-12-21); ``navigation.max_recorded_tilt_rad`` can leave them out.

One pass over each file, keeping the estimator's ``/state`` messages of the last
:data:`_KEEP_S` seconds of log time unparsed; when an ``/episode`` of a wanted genotype
arrives (it is published when its execution ends), its states are parsed then. A 2-hour
run's 200 MB recording takes about 20 s here.
"""

from __future__ import annotations

import collections
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from replay.mcap_file import read_recording

__all__ = [
    "PATH_POINTS",
    "ControllerPaths",
    "genotype_key",
    "path_in_start_frame",
    "recorded_paths",
]

# Points per path: 0.25 s apart over a 5 s execution, at most about 2.5 cm apart at the
# fastest recorded gaits (0.45 m per execution), ten times the sway they are kept for.
PATH_POINTS = 20
_KEEP_S = 30.0  # /state kept back: an /episode comes when its execution ends (5 s)


def genotype_key(genotype: Sequence[float] | np.ndarray) -> bytes:
    """A genotype as a dictionary key: its float64 bytes (archives and checkpoints keep
    float64, and a JSON round trip of a float64 is exact, so no rounding is needed, and
    rounding would split values that sit on either side of a rounding boundary)."""
    return np.ascontiguousarray(genotype, dtype=np.float64).tobytes()


def path_in_start_frame(
    times_s: np.ndarray, xy_m: np.ndarray, start: tuple[float, float, float],
    start_s: float, end_s: float, *, points: int = PATH_POINTS,
) -> np.ndarray | None:  # fmt: skip
    """A body path resampled in the frame of its start pose.

    Args:
        times_s: (m,) increasing times of the positions (s), within ``start_s``-``end_s``.
        xy_m: (m, 2) positions in the world (or run) frame (m).
        start: the execution's start pose (x_m, y_m, yaw_rad), same frame, at ``start_s``.
        start_s, end_s: the execution's start and end (s).
        points: how many points to give.

    Returns:
        (points, 2) positions at equal steps of time after ``start_s`` up to ``end_s`` (the
        start itself left out), in the start pose's frame (m); None without a position.
    """
    t = np.asarray(times_s, dtype=float)
    p = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    if len(t) == 0 or not end_s > start_s:
        return None
    x0, y0, yaw = start
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = p[:, 0] - x0, p[:, 1] - y0
    local = np.column_stack([c * dx + s * dy, -s * dx + c * dy])
    t = np.concatenate([[start_s], t])  # the start pose is the path's first point
    local = np.vstack([[0.0, 0.0], local])
    at = start_s + (end_s - start_s) * np.arange(1, points + 1) / points
    return np.column_stack([np.interp(at, t, local[:, 0]), np.interp(at, t, local[:, 1])])


@dataclass(frozen=True)
class ControllerPaths:
    """The paths and largest tilts found for the genotypes asked for."""

    paths_m: np.ndarray  # (n, PATH_POINTS, 2); NaN rows where none was recorded
    # (n,) the largest estimated tilt over all completed executions (rad); NaN where none
    max_tilt_rad: np.ndarray
    seconds: float  # wall time taken to read them

    @property
    def found(self) -> int:
        return int((~np.isnan(self.paths_m).any(axis=(1, 2))).sum())


def recorded_paths(
    recordings: Sequence[Path], genotypes: np.ndarray, *, points: int = PATH_POINTS
) -> ControllerPaths:
    """The body path of each genotype's last completed execution in ``recordings`` (module
    docstring).

    Args:
        recordings: a run's MCAP files in the order they were recorded (missing ones are
            skipped: a run recorded without ``/state`` gives no path).
        genotypes: (n, d) the controllers.

    Returns:
        Their paths (of the last completed execution) and largest tilts (of all completed
        executions); a genotype with no completed execution recorded gets NaN.
    """
    started = time.perf_counter()
    g = np.asarray(genotypes, dtype=float)
    wanted = {genotype_key(row): i for i, row in enumerate(g)}
    paths = np.full((len(g), points, 2), np.nan)
    tilts = np.full(len(g), np.nan)
    for path in recordings:
        if not Path(path).is_file():
            continue
        states: collections.deque[tuple[float, bytes]] = collections.deque()
        for message in read_recording(path).messages:
            if message.key.endswith("/state"):
                states.append((message.log_time_s, message.data))
                while states and states[0][0] < message.log_time_s - _KEEP_S:
                    states.popleft()
            elif message.key.endswith("/episode"):
                episode = json.loads(message.data)
                index = wanted.get(genotype_key(episode["genotype"]))
                if index is None or episode["outcome"] != "completed":
                    continue
                found, tilt_rad = _episode_motion(episode, states, points)
                if found is not None:
                    paths[index] = found
                    tilts[index] = np.fmax(tilts[index], tilt_rad)
    return ControllerPaths(paths, tilts, time.perf_counter() - started)


def _episode_motion(
    episode: dict, states: collections.deque[tuple[float, bytes]], points: int
) -> tuple[np.ndarray | None, float]:
    """An execution's path (None without a state) and its largest tilt (rad)."""
    start_s, end_s = float(episode["start_s"]), float(episode["end_s"])
    times, xy, tilt_rad = [], [], math.nan
    for log_time_s, data in states:
        if log_time_s < start_s - 1.0 or log_time_s > end_s + 1.0:
            continue  # log time is about the state's own: parse only those near
        state = json.loads(data)
        if start_s < state["time_s"] <= end_s:
            times.append(state["time_s"])
            xy.append((state["pose"]["x_m"], state["pose"]["y_m"]))
            tilt_rad = float(np.fmax(tilt_rad, state["tilt_rad"]))
    start = episode["start"]
    path = path_in_start_frame(np.array(times), np.array(xy),
                               (start["x_m"], start["y_m"], start["yaw_rad"]), start_s, end_s,
                               points=points)  # fmt: skip
    return path, tilt_rad
