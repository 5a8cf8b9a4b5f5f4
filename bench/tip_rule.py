"""Which executions of recorded runs would the watchdog's tipping rule have preempted?

The rule (:mod:`scheduler.watchdog`, rule 1) preempts an exploring controller when the tilt
is above ``watchdog.tip_min_tilt_rad`` and, at its current rate, would pass
``robot.fall_tilt_rad`` within ``watchdog.tip_horizon_s``. Its cost is the executions it
cuts short that would not have fallen; its worth, the falls it cuts short in time. Both
can be read off a run's recording: every ``/state`` the watchdog judged is in ``run.mcap``
(tilt, tilt rate, how long the estimate coasted), and every ``/episode`` says when an
execution ran and whether it explored. This replays each exploring execution's states
through :class:`scheduler.watchdog.Watchdog` itself, for each ``(min tilt, horizon)``, and
counts the executions it would have preempted and, of those whose tilt went past the fall
limit, how many it would have preempted first (a *caught* fall). What the robot would have
done after a preemption is not replayed: the robot stands, and the run goes on otherwise.

    .venv/bin/python bench/tip_rule.py RUN_DIR [RUN_DIR ...] [--min-tilt 0.5 0.6 0.7]
        [--horizon 0.1 0.15 0.25]

Measured 2026-12-18 (the two runs the defaults were chosen on): the 2-hour sequential RF-QD
cell of ``bench/paper.py`` at compute scale 1.7 (752 exploring executions, no fall, largest
tilt 0.88 rad) and the concurrent cell at 2.95 that flipped over at its 126th execution
(96 exploring executions, one fall):

| min tilt, horizon | 2 h sequential: preempted | concurrent: preempted | its fall caught |
|---|---|---|---|
| 0.5 rad, 0.25 s | 5.2 % | 15.6 % | yes, 2 s before |
| 0.6 rad, 0.25 s | 1.2 % | 5.2 % | yes |
| 0.7 rad, 0.25 s | 0.8 % | 3.1 % | yes |
| 0.5 rad, 0.15 s | 1.9 % | 7.3 % | yes |

Only 0.5 rad with 0.25 s preempts ``tests/test_runtime.py``'s flipping controller (it tips
over from standing 2.6 s in) before it falls; 0.6 or 0.7 with 0.25 s, and 0.5 with 0.15 s,
let it fall. So the default is 0.5 rad and 0.25 s.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from replay.recorder import read_recording  # noqa: E402
from rfqd_rt.config import ExperimentConfig, parse_config  # noqa: E402
from scheduler.watchdog import SafetyCause, Watchdog  # noqa: E402


@dataclass(frozen=True)
class Replayed:
    explorations: int
    preempted: int  # exploring executions the rule would have cut short
    falls: int  # exploring executions whose tilt went past the fall limit
    caught: int  # of those, preempted before


def _states_and_explorations(run: Path) -> tuple[list[dict], list[tuple[float, float]]]:
    rec = read_recording(
        run / "run.mcap",
        keep=lambda k: k.endswith("/state") or k.endswith("/episode"),
        attachments=False,
    )
    states, windows = [], []
    for m in rec.messages:
        data = json.loads(m.data)
        if m.key.endswith("/state"):
            states.append(data)
        elif data["mode"] == "explore":
            windows.append((data["start_s"], data["end_s"]))
    return states, windows


def replay(
    config: ExperimentConfig, states: list[dict], windows: list[tuple[float, float]],
    *, min_tilt_rad: float, horizon_s: float,
) -> Replayed:  # fmt: skip
    """The rule with ``min_tilt_rad`` and ``horizon_s`` over the exploring ``windows``
    (start, end in run time, s) of a run's ``states`` (its ``/state`` messages)."""
    dog = Watchdog(
        exploration_radius_m=1e6, recovery_radius_m=2e6, fall_tilt_rad=config.robot.fall_tilt_rad,
        mocap_stale_s=config.watchdog.mocap_stale_s, preempt_on_exploration_exit=False,
        max_coast_s=config.watchdog.max_coast_s, tip_min_tilt_rad=min_tilt_rad,
        tip_horizon_s=horizon_s,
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--min-tilt", nargs="+", type=float, default=[0.5, 0.6, 0.7])
    parser.add_argument("--horizon", nargs="+", type=float, default=[0.1, 0.15, 0.25])
    args = parser.parse_args()
    config = parse_config("", [])
    for run in args.runs:
        if not (run / "run.mcap").is_file():
            parser.error(f"{run}: no run.mcap (a run folder with its recording is needed)")
        states, windows = _states_and_explorations(run)
        print(f"{run}: {len(windows)} exploring executions, {len(states)} states")
        print("| min tilt (rad) | horizon (s) | preempted | falls | caught |")
        print("|---|---|---|---|---|")
        for min_tilt in args.min_tilt:
            for horizon in args.horizon:
                r = replay(config, states, windows, min_tilt_rad=min_tilt, horizon_s=horizon)
                share = 100 * r.preempted / max(1, r.explorations)
                print(f"| {min_tilt} | {horizon} | {r.preempted} ({share:.1f} %) | {r.falls} | "
                      f"{r.caught} |")  # fmt: skip


if __name__ == "__main__":
    main()
