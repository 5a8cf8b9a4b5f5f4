"""How well the dynamics model predicts the outcome of controllers it has never seen.

Collects ``--evaluations`` executions on the simulated robot, of the controllers a
reset-free MAP-Elites run tries (``--genotypes map-elites``, the default: what the model is
asked about in a run) or of uniform random ones (``--genotypes random``),
(reset-free, as in a run; the robot is carried back to the centre when it strays beyond
the recovery zone, which only matters for collecting data), trains the ensemble on the
transitions of all but the last ``--test`` executions, then predicts the final descriptor
of each held-out execution from its real start state and compares with what happened.
The baseline is the constant predictor: the mean displacement of the training executions.

Prints the median and mean error (cm) of both, and the training report.

    .venv/bin/python bench/model_accuracy.py [--evaluations 300] [--test 50] [--seed 0]

With ``--run RUN_DIR`` it reads a recorded run instead and reports, per ``--block`` of
executions, the error of the model on the controllers the BSP actually chose and its ratio to
the ensemble's disagreement (:mod:`replay.prediction_accuracy`).

    .venv/bin/python bench/model_accuracy.py --run runs/<id> [--block 30]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from replay.buffer import TransitionBuffer
from replay.prediction_accuracy import prediction_blocks, recorded_episodes
from rfqd_rt.config import ExperimentConfig, parse_config
from rfqd_rt.controller import PeriodicGaitController
from rfqd_rt.model import ProbabilisticEnsemble, Transitions, execution_transitions
from rfqd_rt.qd import MapElites
from rfqd_rt.seeding import rng_for
from rfqd_rt.task import arc_fitness, descriptor
from scheduler.clock import LoopClock, run_simulated
from scheduler.estimator import KalmanPoseEstimator
from scheduler.execution import execute_controller
from scheduler.pose_tracking import RunFrame
from scheduler.taskgroup import owned_tasks


def collect(config: ExperimentConfig, evaluations: int, seed: int, source: str) -> list[dict]:
    """Executions: start state, genotype, transitions and measured descriptor.

    ``source`` "random": uniform genotypes; "map-elites": the genotypes a reset-free
    MAP-Elites run would try (random start, then Iso+LineDD offspring of its archive).
    """
    rng = rng_for(seed, "bench-genotypes")
    loop = MapElites.from_config(config, rng)
    records: list[dict] = []
    with QuteeSimulation(config.sim) as world:
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng_for(seed, "mocap"))
        estimator = KalmanPoseEstimator(config.estimator, config.mocap)
        clock = LoopClock()

        async def main() -> None:
            async def track() -> None:
                async for frame in mocap.frames():
                    estimator.update(frame)

            async with owned_tasks() as tasks:
                tracker = tasks.create_task(track())
                await robot.stand()
                frame = RunFrame(estimator.estimate(clock.now_s()).pose2d())

                def body():
                    return frame.body(estimator.estimate(clock.now_s()))

                for _ in range(evaluations):
                    genotype = rng.random(24) if source == "random" else loop.ask()
                    start = frame.pose(estimator.estimate(clock.now_s()))
                    trace = await execute_controller(
                        robot, PeriodicGaitController(genotype, config.controller), clock,
                        control_hz=config.robot.control_hz,
                        duration_s=config.controller.execution_s, observe_body=body,
                    )  # fmt: skip
                    end = frame.pose(estimator.estimate(clock.now_s()))
                    bd = descriptor(start, end)
                    turn = end.relative_to(start).yaw_rad
                    loop.tell(genotype, arc_fitness(float(bd[0]), float(bd[1]), turn), bd, [turn])
                    records.append(
                        {
                            "genotype": genotype,
                            "start_state": trace.states[0],
                            "descriptor": bd,
                            "transitions": execution_transitions(
                                trace.states, genotype, config.controller,
                                control_hz=config.robot.control_hz, step_hz=config.model.step_hz,
                            ),
                        }
                    )  # fmt: skip
                    if end.distance_from_origin_m() > config.zones.recovery_radius_m:
                        # Data collection only: carry the robot back to the centre.
                        p = world.base_pose()
                        world.bullet.resetBasePositionAndOrientation(
                            world.robot_id, (frame.origin.x_m, frame.origin.y_m, p.position_m[2]),
                            p.quaternion_xyzw,
                        )  # fmt: skip
                        await robot.stand()
                tracker.cancel()

        run_simulated(main, world)
    return records


def save_records(path: Path, records: list[dict]) -> None:
    np.savez_compressed(
        path,
        genotypes=np.stack([r["genotype"] for r in records]),
        start_states=np.stack([r["start_state"] for r in records]),
        descriptors=np.stack([r["descriptor"] for r in records]),
        states=np.stack([r["transitions"].states for r in records]),
        actions=np.stack([r["transitions"].actions for r in records]),
        next_states=np.stack([r["transitions"].next_states for r in records]),
    )


def load_records(path: Path) -> list[dict]:
    data = np.load(path)
    return [
        {
            "genotype": data["genotypes"][i],
            "start_state": data["start_states"][i],
            "descriptor": data["descriptors"][i],
            "transitions": Transitions(
                data["states"][i], data["actions"][i], data["next_states"][i]
            ),
        }
        for i in range(len(data["genotypes"]))
    ]


def evaluate(config: ExperimentConfig, records: list[dict], test: int, seed: int) -> dict:
    train, held_out = records[:-test], records[-test:]
    buffer = TransitionBuffer(config.model.buffer_capacity)
    for i, r in enumerate(train):
        buffer.add(r["transitions"], i)
    model = ProbabilisticEnsemble(
        config.model, config.controller, control_hz=config.robot.control_hz, seed=seed
    )
    report = model.train(buffer.transitions(), rng_for(seed, "training"))
    starts = np.stack([r["start_state"] for r in held_out])
    genotypes = np.stack([r["genotype"] for r in held_out])
    truth = np.stack([r["descriptor"] for r in held_out])
    rollout = model.rollout(starts, genotypes)
    model_error = np.linalg.norm(rollout.descriptors - truth, axis=1)
    mean_displacement = np.mean([r["descriptor"] for r in train], axis=0)
    constant_error = np.linalg.norm(truth - mean_displacement, axis=1)
    return {
        "report": report,
        "model_cm": model_error * 100,
        "constant_cm": constant_error * 100,
        "disagreement_cm": rollout.disagreement * 100,
    }


def print_run_blocks(run: Path, block: int) -> None:
    """Per block of a recorded run: the model's error on the controllers it chose."""
    blocks = prediction_blocks(recorded_episodes(run), block=block)
    print(f"{run}: the model's picks (BSP and imagined homing), per block of {block} executions")
    print("| executions | picks | median error (cm) | median disagreement (cm) | "
          "median error / disagreement | median predictive spread (cm) | median error / "
          "predictive spread |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for b in blocks:
        std, ratio = 100 * b.median_predicted_std_m, b.median_predictive_ratio
        print(f"| {b.first + 1}-{b.last + 1} | {b.picks} | {100 * b.median_error_m:.1f} | "
              f"{100 * b.median_disagreement_m:.1f} | {b.median_ratio:.2f} | {std:.1f} | "
              f"{ratio:.2f} |")  # fmt: skip
    if not blocks:
        print("(no execution chosen by the model in this run)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=300)
    parser.add_argument("--test", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--genotypes", choices=["map-elites", "random"], default="map-elites",
        help="which controllers: those a MAP-Elites run tries (default), or uniform random",
    )  # fmt: skip
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument(
        "--data", type=Path, help="npz of collected executions: read if it exists, else written"
    )
    parser.add_argument(
        "--run", type=Path, metavar="RUN_DIR",
        help="instead: the error on a recorded run's own picks (the BSP's), per block",
    )  # fmt: skip
    parser.add_argument("--block", type=int, default=30, help="executions per block (--run)")
    args = parser.parse_args()
    if args.run is not None:
        print_run_blocks(args.run, args.block)
        return
    config = parse_config("", args.overrides)
    t0 = time.perf_counter()
    if args.data and args.data.exists():
        records = load_records(args.data)
        print(f"read {len(records)} executions from {args.data}")
    else:
        records = collect(config, args.evaluations, args.seed, args.genotypes)
        print(f"collected {len(records)} executions in {time.perf_counter() - t0:.0f} s")
        if args.data:
            save_records(args.data, records)
    result = evaluate(config, records, args.test, args.seed)
    r = result["report"]
    print(
        f"trained on {r.transitions} transitions: {r.epochs} epochs in {r.duration_s:.1f} s, "
        f"holdout NLL {r.holdout_nll_before:+.2f} -> {r.holdout_nll:+.2f}, MSE {r.holdout_mse:.3f}"
    )
    m, c = result["model_cm"], result["constant_cm"]
    print(
        f"final-descriptor error on the last {args.test} controllers ({args.genotypes}), "
        "unseen in training:"
    )
    print(f"  model              median {np.median(m):5.1f} cm   mean {m.mean():5.1f} cm")
    print(f"  constant (mean)    median {np.median(c):5.1f} cm   mean {c.mean():5.1f} cm")
    print(f"  ratio model/constant (median): {np.median(m) / np.median(c):.2f}")
    corr = np.corrcoef(result["disagreement_cm"], m)[0, 1]
    print(f"  disagreement median {np.median(result['disagreement_cm']):.1f} cm, "
          f"correlation with error {corr:+.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
