"""Do the controllers a run stopped for tipping the robot fall when run again from standing?

The watchdog stops an exploring controller whose body is tipping (``scheduler.watchdog``,
rule 1) and the session stands the robot. Whether standing saves it is not in a run's
recording past its one fall: this replays every controller a run stopped for tipping, each
from standing at the arena's centre in a fresh simulation (seed 0), through a
:class:`scheduler.session.Session` with the run's safety rules, and counts how many tip
again (preempted) and how many of those the robot still falls from.

    python -m bench.diagnostics.tip_reaction RUN_DIR... [--limit N] [--crouch-s S...]
        [--elbow-rad A] [--set SECTION.KEY=VALUE]

Each reaction compared is a ``watchdog.tip_crouch_s`` (0: stand at once, the reaction
before 2026-12-18; default 0 and the config's), at ``--elbow-rad``; per reaction it prints
how many tip again, the falls, the near falls (past 0.8 rad without falling) and the
largest tilt of each trial (median, 90th percentile, max).

What it measured: docs/results/2026-12-23-tipping-diagnostics.md.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.diagnostics.tip_rule import exploring_records, recordings
from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt.algorithm import RFQD, Context, Plan
from rfqd_rt.config import ConfigError, ExperimentConfig, parse_config, parse_recorded_config
from scheduler.episode import StopReason
from scheduler.runtime.bus import Bus
from scheduler.runtime.clock import run_simulated
from scheduler.session import Session
from scheduler.watchdog import SafetyCause

# A gait with every gene at mid-range: after the replayed controller, one completed
# execution ends the trial (it walks, the robot does not tip).
_AFTER = np.full(24, 0.5)


@dataclass(frozen=True)
class Trial:
    """One controller replayed from standing."""

    tipped: bool  # preempted for tipping again
    fell: bool  # the robot fell all the same
    peak_tilt_rad: float  # the body's largest tilt from upright, over the whole trial


@dataclass(frozen=True)
class Replayed:
    controllers: int
    tipped: int  # preempted for tipping again, from standing
    falls: int  # the robot fell all the same
    peak_tilt_rad: tuple[float, float, float]  # median, 90th percentile, largest
    near_falls: int  # trials whose tilt passed NEAR_FALL_RAD without a fall


# A tilt this close to the fall limit (1 rad) without falling is counted apart: falls are rare
# (1 in 130), the tilt a reaction lets a tipping body reach is the finer measure.
NEAR_FALL_RAD = 0.8


class _TiltWatched(QuteeSimulation):
    """The simulation, keeping the body's largest tilt over every physics step."""

    peak_tilt_rad = 0.0

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            super().step()
            self.peak_tilt_rad = max(self.peak_tilt_rad, self.tilt_rad())


def tipping_controllers(run: Path) -> list[np.ndarray]:
    """(24,) genotypes of the executions ``run`` stopped for tipping the robot, in order."""
    return [r["genotype"] for r in exploring_records(run) if r["tipped"]]


class _FirstThenWalk(RFQD):
    """The random variant, but its first controller is ``first`` and every later one
    :data:`_AFTER`."""

    def __init__(self, config: ExperimentConfig, first: np.ndarray) -> None:
        super().__init__(config)
        self._next = [np.asarray(first, dtype=np.float64)]

    def plan(self, context: Context) -> Plan:  # type: ignore[override]
        plan = super().plan(context)
        chosen = self._next.pop() if self._next else _AFTER
        return dataclasses.replace(plan, genotype=chosen.copy())  # type: ignore[arg-type]


def replay_one(config: ExperimentConfig, genotype: np.ndarray) -> Trial:
    """``genotype`` run once from standing under ``config``'s safety rules."""
    trial = dataclasses.replace(
        config, run=dataclasses.replace(config.run, variant="random", evaluations=1)
    )
    with _TiltWatched(trial.sim) as world:
        session = Session(
            config=trial, robot=SimulatedQutee(world, trial.robot),
            mocap=SimulatedMocap(world, trial.mocap, np.random.default_rng(0)),
            algorithm=_FirstThenWalk(trial, genotype), bus=Bus(trial.run.name),
        )  # fmt: skip
        summary = run_simulated(session.run, world)
        peak = world.peak_tilt_rad
    tipped = session.safety_counts.get(SafetyCause.TIPPING, 0) > 0
    return Trial(tipped, summary.stop_reason is StopReason.FALL, peak)


def replay_from_standing(config: ExperimentConfig, genotypes: list[np.ndarray]) -> Replayed:
    """Each of ``genotypes`` run once from standing (:func:`replay_one`).

    Raises:
        ValueError: ``genotypes`` is empty.
    """
    if not genotypes:
        raise ValueError("replay_from_standing: no genotypes")
    trials = [replay_one(config, g) for g in genotypes]
    peaks = np.array([t.peak_tilt_rad for t in trials])
    return Replayed(
        controllers=len(trials),
        tipped=sum(t.tipped for t in trials),
        falls=sum(t.fell for t in trials),
        peak_tilt_rad=(
            float(np.median(peaks)),
            float(np.percentile(peaks, 90)),
            float(peaks.max()),
        ),
        near_falls=sum(t.peak_tilt_rad > NEAR_FALL_RAD and not t.fell for t in trials),
    )


def with_crouch(config: ExperimentConfig, crouch_s: float, elbow_rad: float) -> ExperimentConfig:
    """``config`` whose tipping preemptions crouch ``crouch_s`` at ``elbow_rad`` (0 s: stand
    at once)."""
    watchdog = dataclasses.replace(
        config.watchdog, tip_crouch_s=crouch_s, tip_crouch_elbow_rad=elbow_rad
    )
    return dataclasses.replace(config, watchdog=watchdog)


def main() -> None:
    defaults = parse_config("", []).watchdog
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", metavar="RUN_DIR",
                        help="run folders whose tipping stops are replayed, pooled")  # fmt: skip
    parser.add_argument("--limit", type=int, default=0, help="only the first N (0: all)")
    parser.add_argument(
        "--crouch-s", type=float, nargs="+", default=[0.0, defaults.tip_crouch_s],
        help="reactions compared: watchdog.tip_crouch_s of each (0: stand at once; default: "
        f"0 and {defaults.tip_crouch_s})",
    )  # fmt: skip
    parser.add_argument("--elbow-rad", type=float, default=defaults.tip_crouch_elbow_rad,
                        help="watchdog.tip_crouch_elbow_rad of the crouches")  # fmt: skip
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a key of the replays' config, e.g. sim.foot_friction=0.8 "
                        "(repeatable)")  # fmt: skip
    args = parser.parse_args()
    for run in args.runs:
        try:
            recordings(run)
        except FileNotFoundError as err:
            parser.error(str(err))
    if args.limit < 0:
        parser.error(f"--limit {args.limit}: must be >= 0")
    genotypes = [g for run in args.runs for g in tipping_controllers(run)]
    if args.limit:
        genotypes = genotypes[: args.limit]
    if not genotypes:
        parser.error("no execution of these runs was stopped for tipping: nothing to replay")
    # The first run's safety rules (tilt limit, tipping rule) for every trial.
    try:
        config = parse_recorded_config((args.runs[0] / "config.toml").read_text(), args.set)
        reactions = [with_crouch(config, s, args.elbow_rad) for s in args.crouch_s]
    except ConfigError as err:
        parser.error(str(err))
    overrides = f", with {', '.join(args.set)}" if args.set else ""
    print(f"{len(genotypes)} controllers stopped for tipping; each replayed from standing "
          f"under {len(reactions)} reactions{overrides}")  # fmt: skip
    print("| reaction | tipped again | falls | near falls (> 0.8 rad) "
          "| peak tilt median / p90 / max (rad) |")  # fmt: skip
    print("|---|---|---|---|---|")
    for crouch_s, reaction in zip(args.crouch_s, reactions, strict=True):
        name = (
            "stand at once" if crouch_s == 0 else f"crouch {crouch_s:g} s at {args.elbow_rad:g} rad"
        )
        r = replay_from_standing(reaction, genotypes)
        peaks = " / ".join(f"{v:.2f}" for v in r.peak_tilt_rad)
        print(f"| {name} | {r.tipped} | {r.falls} | {r.near_falls} | {peaks} |", flush=True)


if __name__ == "__main__":
    main()
