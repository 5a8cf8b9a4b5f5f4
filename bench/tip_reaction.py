"""Do the controllers a run stopped for tipping the robot fall when run again from standing?

The watchdog stops an exploring controller whose body is tipping (``scheduler.watchdog``,
rule 1) and the session stands the robot. Whether standing saves it is not in a run's
recording past its one fall: this replays every controller a run stopped for tipping, each
from standing at the arena's centre in a fresh simulation (seed 0), through a
:class:`scheduler.session.Session` with the run's safety rules, and counts how many tip
again (preempted) and how many of those the robot still falls from.

    .venv/bin/python bench/tip_reaction.py RUN_DIR [--limit N]

Measured 2026-12-18 on the 2-hour concurrent RF-QD cell of ``bench/paper.py`` at compute
scale 2.95 with the tipping rule and the tip ban (130 controllers stopped for tipping; it
fell at the 1,015th execution, 0.2 s after such a stop): 110 of the 130 tip again from
standing, and the robot falls once (the controller it fell from). Two other reactions were
tried by replacing the session's stand, on the same 130, and not kept: torque held at the
measured joint angles, then ramped to the stand over 1 s: 10 falls; limp for 1 s (which
does stop the one fall: largest tilt 0.84 rad), then ramped to the stand over 1 s: 37
falls, standing up from the collapsed pose tips the robot over. The one that falls was not
stopped at an extreme tilt rate either (3.9 rad/s; 33 of the 130 were at least as fast).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))  # its sibling tip_rule.py reads the recordings

from tip_rule import exploring_records  # noqa: E402

from drivers.sim_mocap import SimulatedMocap  # noqa: E402
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee  # noqa: E402
from rfqd_rt.algorithm import RFQD, Context, Plan  # noqa: E402
from rfqd_rt.config import ExperimentConfig, parse_config  # noqa: E402
from scheduler.bus import Bus  # noqa: E402
from scheduler.clock import run_simulated  # noqa: E402
from scheduler.episode import StopReason  # noqa: E402
from scheduler.session import Session  # noqa: E402
from scheduler.watchdog import SafetyCause  # noqa: E402

# A gait with every gene at mid-range: after the replayed controller, one completed
# execution ends the trial (it walks, the robot does not tip).
_AFTER = np.full(24, 0.5)


@dataclass(frozen=True)
class Replayed:
    controllers: int
    tipped: int  # preempted for tipping again, from standing
    falls: int  # the robot fell all the same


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


def replay_one(config: ExperimentConfig, genotype: np.ndarray) -> tuple[bool, bool]:
    """``genotype`` run once from standing under ``config``'s safety rules: (tipped again,
    the robot fell)."""
    trial = dataclasses.replace(
        config, run=dataclasses.replace(config.run, variant="random", evaluations=1)
    )
    with QuteeSimulation(trial.sim) as world:
        session = Session(
            config=trial, robot=SimulatedQutee(world, trial.robot),
            mocap=SimulatedMocap(world, trial.mocap, np.random.default_rng(0)),
            algorithm=_FirstThenWalk(trial, genotype), bus=Bus(trial.run.name),
        )  # fmt: skip
        summary = run_simulated(session.run, world)
    tipped = session.safety_counts.get(SafetyCause.TIPPING, 0) > 0
    return tipped, summary.stop_reason is StopReason.FALL


def replay_from_standing(config: ExperimentConfig, genotypes: list[np.ndarray]) -> Replayed:
    """Each of ``genotypes`` run once from standing (:func:`replay_one`)."""
    results = [replay_one(config, g) for g in genotypes]
    return Replayed(
        len(results), sum(tipped for tipped, _ in results), sum(fell for _, fell in results)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, metavar="RUN_DIR")
    parser.add_argument("--limit", type=int, default=0, help="only the first N (0: all)")
    args = parser.parse_args()
    if not (args.run / "run.mcap").is_file():
        parser.error(f"{args.run}: no run.mcap (a run folder with its recording is needed)")
    if args.limit < 0:
        parser.error(f"--limit {args.limit}: must be >= 0")
    genotypes = tipping_controllers(args.run)
    if args.limit:
        genotypes = genotypes[: args.limit]
    config = parse_config((args.run / "config.toml").read_text(), [])
    print(f"{args.run}: {len(genotypes)} controllers stopped for tipping; replaying each")
    r = replay_from_standing(config, genotypes)
    print(f"tipped again from standing: {r.tipped} of {r.controllers}; the robot fell: {r.falls}")


if __name__ == "__main__":
    main()
