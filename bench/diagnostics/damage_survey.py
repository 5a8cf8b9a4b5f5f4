"""Which of a repertoire's controllers can still walk a damaged robot at all?

``rfqd-rt navigate --damage LEG`` can only adapt with controllers that move the damaged
robot without tipping it over. This runs every controller of a run's archive once, from
standing in a fresh simulation (no walls), for one execution (``controller.execution_s``),
with the leg intact, limp (``--damage-kind limp``: no force) and locked (held at its stand
angles), under the watchdog's tipping rule (``scheduler.watchdog``, judged on the true tilt
at every control tick, its rate over the last three ticks: the simulation's truth, not the
estimator's), and counts per case:

- how many finish the execution untipped (``untipped``), how many the rule stops
  (``tipped``, with the median time of the stop from the controller's start), and how many
  fall before it can (tilt past ``robot.fall_tilt_rad``);
- for the untipped ones, where they take the robot: the median distance, and how many of the
  eight 45-degree sectors of the start frame their displacements point into (8: every
  direction is still reachable by some controller; the maze needs several).

    python -m bench.diagnostics.damage_survey RUN_DIR [--leg 1] [--jobs 2] [--limit N]
        [--set SECTION.KEY=VALUE]

Each execution starts as the run's config says: jumping to the first targets, or ramped in
from the stand (``--set controller.ramp_s=0.3``).

What it measured: docs/results/2026-12-23-tipping-diagnostics.md.
"""

from __future__ import annotations

import argparse
import math
import statistics
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.sim_qutee import QuteeSimulation
from rfqd_rt.config import (
    ExperimentConfig,
    apply_overrides,
    config_from_mapping,
    config_to_mapping,
)
from rfqd_rt.controller import N_JOINTS, PeriodicGaitController
from scheduler.navigation.trials import DAMAGE_KINDS, apply_damage, leg_joints, load_repertoire
from scheduler.watchdog import SafetyCause, Watchdog

CASES = ("intact", *DAMAGE_KINDS)
SECTORS = 8  # 45-degree sectors of the start frame that the displacements are sorted into
_RATE_TICKS = 3  # the tilt rate is taken over this many control ticks


@dataclass(frozen=True)
class Outcome:
    """One controller, once, from standing."""

    tipped_at_s: float | None  # when the tipping rule stopped it (None: it did not)
    fell: bool  # past the fall limit before the rule stopped it
    displacement_m: tuple[float, float]  # in the start frame, at the end or at the stop


def run_one(config: ExperimentConfig, genotype: np.ndarray, case: str, leg: int) -> Outcome:
    """``genotype`` for one execution from standing, the leg damaged as ``case`` says."""
    watchdog = Watchdog.tilt_rules(config)
    tick_s = 1.0 / config.robot.control_hz
    steps = round(config.sim.physics_hz * tick_s)
    with QuteeSimulation(config.sim) as world:
        if case != "intact":
            apply_damage(world, leg, case)
        world.set_joint_targets(np.zeros(N_JOINTS))
        world.step(round(config.robot.stand_s * config.sim.physics_hz))
        start = world.base_pose()
        # Ramped in from the stand as an execution is (controller.ramp_s; the run's config).
        controller = PeriodicGaitController(genotype, config.controller).starting_from(
            world.joint_state().positions_rad
        )
        tilts = [world.tilt_rad()]
        tipped_at, fell = None, False
        for tick in range(round(config.controller.execution_s / tick_s)):
            world.set_joint_targets(controller.targets_at(tick * tick_s))
            world.step(steps)
            tilts.append(world.tilt_rad())
            back = min(_RATE_TICKS, len(tilts) - 1)
            verdict = watchdog.judge_state(
                distance_from_centre_m=0.0, tilt_rad=tilts[-1], exploring=True,  # no zones
                tilt_rate_rad_s=(tilts[-1] - tilts[-1 - back]) / (back * tick_s),
            )  # fmt: skip
            if verdict.cause is SafetyCause.FALL:
                fell = True
                break
            if verdict.cause is SafetyCause.TIPPING:
                tipped_at = (tick + 1) * tick_s
                break
        end = world.base_pose()
    moved = end.to_pose2d().relative_to(start.to_pose2d())
    return Outcome(tipped_at, fell, (moved.x_m, moved.y_m))


def _run_one(job: tuple[ExperimentConfig, np.ndarray, str, int]) -> Outcome:
    return run_one(*job)


@dataclass(frozen=True)
class Survey:
    """One damage case over every controller."""

    case: str
    controllers: int
    untipped: int
    tipped: int
    falls: int
    median_stop_s: float  # nan when none tipped
    median_distance_m: float  # of the untipped; nan when none
    sectors: int  # of SECTORS that the untipped displacements point into


def summarise(case: str, outcomes: list[Outcome]) -> Survey:
    """The counts of :class:`Survey` from one case's outcomes.

    Raises:
        ValueError: ``outcomes`` is empty.
    """
    if not outcomes:
        raise ValueError(f"summarise({case!r}): no outcomes")
    untipped = [o for o in outcomes if o.tipped_at_s is None and not o.fell]
    stops = [o.tipped_at_s for o in outcomes if o.tipped_at_s is not None]
    moves = [o.displacement_m for o in untipped]
    sectors = {
        int((math.atan2(y, x) % math.tau) // (math.tau / SECTORS)) for x, y in moves
    }  # fmt: skip
    return Survey(
        case=case, controllers=len(outcomes), untipped=len(untipped), tipped=len(stops),
        falls=sum(o.fell for o in outcomes),
        median_stop_s=statistics.median(stops) if stops else math.nan,
        median_distance_m=statistics.median(math.hypot(*m) for m in moves) if moves else math.nan,
        sectors=len(sectors),
    )  # fmt: skip


def survey(
    config: ExperimentConfig, genotypes: np.ndarray, *, cases: tuple[str, ...] = CASES,
    leg: int = 1, jobs: int = 1,
) -> list[Survey]:  # fmt: skip
    """Every one of ``genotypes`` ((n, 24)) under every case, over ``jobs`` processes."""
    leg_joints(leg)  # a wrong leg fails before anything runs
    for case in cases:
        if case not in CASES:
            raise ValueError(f"case {case!r}: must be one of {', '.join(CASES)}")
    work = [(config, g, case, leg) for case in cases for g in genotypes]
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            outcomes = list(pool.map(_run_one, work, chunksize=8))
    else:
        outcomes = [_run_one(job) for job in work]
    n = len(genotypes)
    return [summarise(case, outcomes[k * n : (k + 1) * n]) for k, case in enumerate(cases)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, metavar="RUN_DIR", help="a run folder with a checkpoint")
    parser.add_argument("--leg", type=int, default=1, help="the damaged leg (1-4; default 1)")
    parser.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--limit", type=int, default=0, help="only the first N controllers")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a key of the run's config, e.g. controller.ramp_s=0.3 "
                        "(repeatable)")  # fmt: skip
    args = parser.parse_args()
    if args.jobs < 1 or args.limit < 0:
        parser.error(f"--jobs {args.jobs} must be >= 1 and --limit {args.limit} >= 0")
    try:
        repertoire, config = load_repertoire(args.run)
        config = config_from_mapping(apply_overrides(config_to_mapping(config), args.set))
        leg_joints(args.leg)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    genotypes = repertoire.genotypes[: args.limit or None]
    print(f"{len(genotypes)} controllers of {repertoire.source}, each once from standing "
          f"for {config.controller.execution_s:g} s (ramped in over "
          f"{config.controller.ramp_s:g} s); leg {args.leg} as each row says")  # fmt: skip
    print("| leg | untipped | stopped for tipping (median at) | falls "
          f"| untipped: median distance, sectors of {SECTORS} |")  # fmt: skip
    print("|---|---|---|---|---|")
    for s in survey(config, genotypes, leg=args.leg, jobs=args.jobs):
        print(f"| {s.case} | {s.untipped} of {s.controllers} | {s.tipped} "
              f"({s.median_stop_s:.2f} s) | {s.falls} | {s.median_distance_m:.2f} m, "
              f"{s.sectors} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
