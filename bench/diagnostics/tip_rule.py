"""Which executions of recorded runs would the watchdog's tipping rule have preempted?

The rule (:mod:`scheduler.watchdog`, rule 1) preempts an exploring controller when, for a
tier of ``watchdog.tip_tiers``, the tilt is above the tier's and, at its current rate, would
pass ``robot.fall_tilt_rad`` within the tier's horizon. Its cost is the executions it
cuts short that would not have fallen; its worth, the falls it cuts short in time. Both can
be read off a run's recording: the ``/state`` the watchdog judged are in ``run.mcap`` and a
resumed run's ``run-2.mcap``... (tilt, tilt rate, how long the estimate coasted; thinned,
below), and every ``/episode`` says when an execution ran and whether it explored. This
replays each exploring execution's states through :class:`scheduler.watchdog.Watchdog`
itself, for each ``(min tilt, horizon)``, and counts the executions it would have preempted
and, of those whose tilt went past the fall limit, how many it would have preempted first
(a *caught* fall). What the robot would have done after a preemption is not replayed: the
robot stands, and the run goes on otherwise.
The recording keeps 25 of the 100 ``/state`` per second the watchdog judges
(``recording.rates``), so the replay sees fewer tipping states than the live rule did and
counts fewer preemptions (on the two 2-hour concurrent cells with the crouch, 54 and 83
at 0.5 rad and 0.25 s against 92 and 124 live): compare rules by ratio.

    python -m bench.diagnostics.tip_rule RUN_DIR [RUN_DIR ...] [--min-tilt 0.5 0.6 0.7]
        [--horizon 0.1 0.15 0.25] [--fast-tilt 0.35] [--fast-horizon 0 0.1]
        [--neighbours 0.1 0.2 0.3]

``--fast-tilt`` and ``--fast-horizon`` add a second tier (the shipped second tier of
``watchdog.tip_tiers`` is 0.35 rad, 0.1 s) to every row: off (0) by default, so that a row
is the one tier it names.

``--neighbours R...`` asks something else of a run recorded *with* the rule: are the
controllers the watchdog stopped for tipping the robot alike? For each radius R, the
exploring executions are split into those within R (Euclidean, in genotype space) of an
earlier tipping one and the others, and for each part it counts how many tipped too and
how many were added to the archive. That is what ``imagination.tip_ban_radius`` would have
withheld (the BSP would have picked something else instead, which this does not replay).

What it measured: docs/results/2026-12-23-tipping-diagnostics.md.
"""

from __future__ import annotations

import argparse
import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from replay.mcap_file import read_recording
from replay.run_directory import RunDirectory
from rfqd_rt.config import ExperimentConfig, parse_config
from rfqd_rt.imagination import near_any
from scheduler.watchdog import SafetyCause, Watchdog


@dataclass(frozen=True)
class Replayed:
    explorations: int
    preempted: int  # exploring executions the rule would have cut short
    falls: int  # exploring executions whose tilt went past the fall limit
    caught: int  # of those, preempted before


def recordings(run: Path) -> list[Path]:
    """``run``'s recordings in segment order: ``run.mcap``, then a resumed run's
    ``run-2.mcap``...

    Raises:
        FileNotFoundError: ``run`` is not a run folder, or holds no recording.
    """
    segments = RunDirectory.existing(run).segments()
    if not segments:
        raise FileNotFoundError(f"{run}: no run.mcap (a run folder with its recording is needed)")
    return segments


def recorded_segments(run: Path, topics: tuple[str, ...]) -> list[list[tuple[str, dict]]]:
    """Each of ``run``'s :func:`recordings`: its messages on ``topics`` (names below
    ``rfqd/<robot>/``) as (topic, parsed JSON).

    One list per segment, because a resumed segment's run time starts again from 0.

    Raises:
        FileNotFoundError: as :func:`recordings`.
    """
    wanted = tuple(f"/{t}" for t in topics)
    found = []
    for segment in recordings(run):
        rec = read_recording(segment, keep=lambda k: k.endswith(wanted), attachments=False)
        found.append([(m.key.rsplit("/", 1)[-1], json.loads(m.data)) for m in rec.messages])
    return found


def _states_and_explorations(run: Path) -> tuple[list[dict], list[tuple[float, float]]]:
    """``run``'s ``/state`` messages and its exploring executions' (start, end) in run time,
    every segment's: a later segment's times are shifted past the one before, whose run
    time they would otherwise repeat."""
    states, windows = [], []
    offset_s = 0.0
    for messages in recorded_segments(run, ("state", "episode")):
        last_s = 0.0
        for topic, data in messages:
            if topic == "state":
                states.append({**data, "time_s": data["time_s"] + offset_s})
                last_s = max(last_s, data["time_s"])
            elif data["mode"] == "explore":
                windows.append((data["start_s"] + offset_s, data["end_s"] + offset_s))
                last_s = max(last_s, data["end_s"])
        offset_s += last_s + 1.0  # past the segment's last state and execution
    return states, windows


def replay(
    config: ExperimentConfig, states: list[dict], windows: list[tuple[float, float]],
    *, min_tilt_rad: float, horizon_s: float, fast_tilt_rad: float = 0.35,
    fast_horizon_s: float = 0.0,
) -> Replayed:  # fmt: skip
    """The rule with ``min_tilt_rad`` and ``horizon_s`` (and the fast tier's
    ``fast_tilt_rad`` and ``fast_horizon_s``; 0: off) over the exploring ``windows`` (start,
    end in run time, s) of a run's ``states`` (its ``/state`` messages)."""
    dog = Watchdog(
        exploration_radius_m=1e6, recovery_radius_m=2e6, fall_tilt_rad=config.robot.fall_tilt_rad,
        mocap_stale_s=config.watchdog.mocap_stale_s, preempt_on_exploration_exit=False,
        max_coast_s=config.watchdog.max_coast_s,
        tip_tiers=[(min_tilt_rad, horizon_s), (fast_tilt_rad, fast_horizon_s)],
    )  # fmt: skip
    times = np.array([s["time_s"] for s in states])
    preempted = falls = caught = 0
    for start, end in windows:
        lo, hi = np.searchsorted(times, [start, end + 0.5])  # a fall may end just after
        tipped = fell = False
        for s in states[lo:hi]:
            verdict = dog.judge_state(
                distance_from_centre_m=0.0, tilt_rad=s["tilt_rad"], exploring=True,
                coasting_s=s["coasting_s"], tilt_rate_rad_s=s["tilt_rate_rad_s"],
            )  # fmt: skip
            if verdict.cause is SafetyCause.FALL:
                fell = True
                break
            tipped = tipped or verdict.cause is SafetyCause.TIPPING
        preempted += tipped
        falls += fell
        caught += fell and tipped
    return Replayed(len(windows), preempted, falls, caught)


@dataclass(frozen=True)
class Neighbourhood:
    radius: float
    near: int  # exploring executions within radius of an earlier tipping one
    near_tipped: int  # of those, stopped for tipping too
    near_added: int  # of those, added to the archive (or replacing an elite)
    others: int
    others_tipped: int


def exploring_records(run: Path) -> list[dict]:
    """Each exploring execution of ``run`` in order: genotype, tipped (the watchdog stopped
    it for tipping the robot) and added (to the archive)."""
    records = []
    for messages in recorded_segments(run, ("episode", "safety")):
        episodes = [data for topic, data in messages if topic == "episode"]
        tip_times = np.array([
            data["time_s"] for topic, data in messages
            if topic == "safety" and data.get("event") == "preemption"
            and data["cause"].startswith("tipping")
        ])  # fmt: skip
        records += [
            {
                "genotype": np.array(e["genotype"]),
                "tipped": e["outcome"] == "preempted"
                and bool(np.any((tip_times >= e["start_s"]) & (tip_times <= e["end_s"] + 0.2))),
                "added": e["verdict"] in ("added", "replaced"),
            }
            for e in episodes
            if e["mode"] == "explore"
        ]
    return records


def neighbourhood(records: list[dict], radius: float) -> Neighbourhood:
    """How the exploring ``records`` (in order: genotype, tipped, added) within ``radius``
    of an earlier tipping one fared, against the others."""
    tippers = np.empty((0, 24))
    near = near_tipped = near_added = others = others_tipped = 0
    for r in records:
        g = np.asarray(r["genotype"], dtype=np.float64).reshape(1, -1)
        if near_any(g, tippers, radius)[0]:  # the imagination's own test
            near += 1
            near_tipped += r["tipped"]
            near_added += r["added"]
        else:
            others += 1
            others_tipped += r["tipped"]
        if r["tipped"]:
            tippers = np.concatenate([tippers, g])
    return Neighbourhood(radius, near, near_tipped, near_added, others, others_tipped)


def _percent(part: int, whole: int) -> str:
    return f"{part} ({100 * part / max(1, whole):.0f} %)"


def print_neighbourhoods(run: Path, radii: list[float]) -> None:
    records = exploring_records(run)
    tipped = sum(r["tipped"] for r in records)
    print(f"{run}: {len(records)} exploring executions, {tipped} stopped for tipping")
    print("| radius | near an earlier tipper: executions, tipped, added "
          "| the others: executions, tipped |")  # fmt: skip
    print("|---|---|---|")
    for radius in radii:
        n = neighbourhood(records, radius)
        print(f"| {radius} | {n.near}, {_percent(n.near_tipped, n.near)}, {n.near_added} | "
              f"{n.others}, {_percent(n.others_tipped, n.others)} |")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--min-tilt", nargs="+", type=float, default=[0.5, 0.6, 0.7])
    parser.add_argument("--horizon", nargs="+", type=float, default=[0.1, 0.15, 0.25])
    parser.add_argument(
        "--fast-tilt", nargs="+", type=float, default=[0.35],
        help="the fast tier's tilt (watchdog.tip_tiers' second), one row each (rad)",
    )  # fmt: skip
    parser.add_argument(
        "--fast-horizon", nargs="+", type=float, default=[0.0],
        help="the fast tier's horizon, one row each (s; 0: off, the default)",
    )  # fmt: skip
    parser.add_argument(
        "--neighbours", nargs="+", type=float, metavar="RADIUS",
        help="instead: how executions near an earlier tipping one fared (genotype distance)",
    )  # fmt: skip
    args = parser.parse_args()
    config = parse_config("", [])
    for run in args.runs:
        try:
            recordings(run)
        except FileNotFoundError as err:
            parser.error(str(err))
        if args.neighbours:
            print_neighbourhoods(run, args.neighbours)
            continue
        states, windows = _states_and_explorations(run)
        print(f"{run}: {len(windows)} exploring executions, {len(states)} states")
        print("| min tilt (rad) | horizon (s) | fast tier (rad, s) | preempted | falls | caught |")
        print("|---|---|---|---|---|---|")
        for min_tilt, horizon, fast_tilt, fast_horizon in itertools.product(
            args.min_tilt, args.horizon, args.fast_tilt, args.fast_horizon
        ):
            r = replay(
                config, states, windows, min_tilt_rad=min_tilt, horizon_s=horizon,
                fast_tilt_rad=fast_tilt, fast_horizon_s=fast_horizon,
            )  # fmt: skip
            share = 100 * r.preempted / max(1, r.explorations)
            fast = f"{fast_tilt}, {fast_horizon}" if fast_horizon > 0 else "off"
            print(f"| {min_tilt} | {horizon} | {fast} | {r.preempted} ({share:.1f} %) | "
                  f"{r.falls} | {r.caught} |")  # fmt: skip


if __name__ == "__main__":
    main()
