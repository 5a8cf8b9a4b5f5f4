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

With ``--diagnose`` it also says where the error comes from (what the issue on the model's
over-confidence asked to measure), on the same held-out controllers:

- *teacher-forced*: each step predicted from the **measured** state, the predicted
  displacements summed: if this is as large as the free rollout's error, the error is in
  the one-step displacement, not in the rollout compounding drift of the state;
- the same two on the last ``--test`` **training** executions (what the model fits of what
  it has seen, against the floor set by the robot's repeatability);
- the error on the ``--test // 4`` held-out controllers predicted most novel against the
  training executions (the BSP's selection, which picks where the model is most wrong);
- calibration: median error / disagreement, and / the predictive spread
  (``Rollout.end_std_m``).

With ``--run RUN_DIR`` it reads a recorded run instead and reports, per ``--block`` of
executions, the error of the model on the controllers the BSP actually chose and its ratio to
the ensemble's disagreement (:mod:`replay.prediction_accuracy`).

    .venv/bin/python bench/model_accuracy.py --run runs/<id> [--block 30]

Measured 2026-12-17 (``--evaluations 300 --test 60 --diagnose``, data seeds 0 and 1):
free rollout 10.1 / 6.5 cm, teacher-forced 9.7 / 7.8 cm (the one-step displacement, not
compounding); on training executions 6.7 / 5.4 cm; the 15 most novel 14.8 / 9.3 cm; error /
disagreement 1.90 / 1.81, error / predictive spread 1.40 / 1.30. The same controller run 5
times reset-free lands within a median 2.1 cm of its mean (10 controllers): the floor.
Tried and not kept (same data): 300 epochs with patience 30 (10.8 cm), 200 hidden units
(11.9), a holdout of whole executions for early stopping (11.2), the pose-change outputs
weighted 10 or 30 times in the loss (9.5 / 6.3 and 9.6: within the training-seed spread of
about 1.5 cm, and it fits the other 33 outputs worse).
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
from rfqd_rt.model import ProbabilisticEnsemble, TrainReport, Transitions, execution_transitions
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


def trained_model(
    config: ExperimentConfig, train: list[dict], seed: int
) -> tuple[ProbabilisticEnsemble, TrainReport]:
    """The ensemble trained on the executions ``train``, and its training report."""
    buffer = TransitionBuffer(config.model.buffer_capacity)
    for i, r in enumerate(train):
        buffer.add(r["transitions"], i)
    model = ProbabilisticEnsemble(
        config.model, config.controller, control_hz=config.robot.control_hz, seed=seed
    )
    return model, model.train(buffer.transitions(), rng_for(seed, "training"))


def evaluate(config: ExperimentConfig, records: list[dict], test: int, seed: int) -> dict:
    train, held_out = records[:-test], records[-test:]
    model, report = trained_model(config, train, seed)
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
        "model": model,
    }


def _integrated(displacements: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """Sum per-step (dx, dy) given in each step's heading frame, headings (steps,): (2,)."""
    c, s = np.cos(headings), np.sin(headings)
    return np.array([(c * displacements[:, 0] - s * displacements[:, 1]).sum(),
                     (s * displacements[:, 0] + c * displacements[:, 1]).sum()])  # fmt: skip


def diagnose(
    config: ExperimentConfig, model: ProbabilisticEnsemble, records: list[dict], test: int
) -> None:
    """Where the error of ``model`` (trained on all but the last ``test`` records) comes
    from (module docstring), printed."""
    from rfqd_rt.archive import knn_novelty
    from rfqd_rt.model import model_targets

    train, held_out = records[:-test], records[-test:]

    def errors(group: list[dict]) -> dict[str, np.ndarray]:
        truth = np.stack([r["descriptor"] for r in group])
        starts = np.stack([r["start_state"] for r in group])
        genotypes = np.stack([r["genotype"] for r in group])
        rollout = model.rollout(starts, genotypes, predictive=True)
        forced = []
        for r in group:
            t = r["transitions"]
            predicted = model.predict(t.states, t.actions)[0].mean(axis=0)
            measured = model_targets(t.states, t.next_states)
            headings = np.concatenate([[0.0], np.cumsum(measured[:-1, 2])])  # measured headings
            forced.append(_integrated(predicted[:, :2], headings))
        assert rollout.end_std_m is not None
        return {
            "free": np.linalg.norm(rollout.descriptors - truth, axis=1),
            "forced": np.linalg.norm(np.stack(forced) - truth, axis=1),
            "disagreement": rollout.disagreement, "std": rollout.end_std_m,
            "descriptors": rollout.descriptors,
        }  # fmt: skip

    held, fitted = errors(held_out), errors(train[-test:])
    seen = np.stack([r["descriptor"] for r in train])
    novel = np.argsort(-knn_novelty(seen, held["descriptors"], config.archive.k))[: test // 4]
    cm = 100.0
    print(f"diagnosis ({test} held-out controllers, median):")
    print(f"  free rollout {cm * np.median(held['free']):.1f} cm, teacher-forced "
          f"{cm * np.median(held['forced']):.1f} cm")  # fmt: skip
    print(f"  on {test} training executions: free {cm * np.median(fitted['free']):.1f} cm, "
          f"teacher-forced {cm * np.median(fitted['forced']):.1f} cm")  # fmt: skip
    print(f"  the {len(novel)} predicted most novel: {cm * np.median(held['free'][novel]):.1f} cm")
    for name, key in (("disagreement", "disagreement"), ("predictive spread", "std")):
        ratio = held["free"] / np.maximum(held[key], 1e-9)
        spread = cm * np.median(held[key])
        print(f"  error / {name}: {np.median(ratio):.2f} (the most novel: "
              f"{np.median(ratio[novel]):.2f}), {name} {spread:.1f} cm")  # fmt: skip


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
    parser.add_argument(
        "--diagnose", action="store_true", help="also where the error comes from (above)"
    )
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
    if args.diagnose:
        diagnose(config, result["model"], records, args.test)


if __name__ == "__main__":
    main()
