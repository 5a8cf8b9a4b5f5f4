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

    python -m bench.diagnostics.model_accuracy [--evaluations 300] [--test 50] [--seed 0]
        [--states estimated|truth]

``--states truth`` trains and judges the model on the simulator's body states and
descriptors of the same executions instead of the estimator's (the run still acts on the
estimate, so the controllers are the same as without it): how much of the error the
estimated states the model trains on are to blame for.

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

    python -m bench.diagnostics.model_accuracy --run runs/<id> [--block 30]
        [--calibration-window 30]

With ``--independent-at K`` (and ``--run``) it trains an ensemble afresh on the data the
run's model had at execution K+1 (``--seeds``; ``--warm-chain N``: also one retrained warm
every ``model.retrain_every`` executions from N earlier, as a run) and judges it and the
run's own predictions on the model picks of the next ``--horizon`` executions, from each
pick's real start state: how much of the picks' error and over-confidence is the choice (the
run's model picked them for being novel and certain) rather than the model.

``--set model.KEY=VALUE`` (repeatable) trains the fresh ensembles with another model config
than the run's, on the same data, judged on the same picks: e.g. ``--set
model.turn_augment=true`` for the quarter-turn images, with ``--set model.images_per_epoch=2``
too for them at the mirror images' compute.

With ``--direct`` too (``--seeds`` with no value skips the fresh ensembles) one more judge
of the same picks: a surrogate from the genotype straight to the descriptor
(:class:`DirectSurrogate`, one example per completed execution before K), what a QD method
without a dynamics model would predict with.

It also gives the error's ratio to the *expected* error the run stated for each pick (the
disagreement times the online calibration's factor, :mod:`rfqd_rt.calibration`), replayed
with ``--calibration-window`` for a recording made before the calibration, and one line for
every pick from the 100th execution on.

What it measured: docs/results/2026-12-24-model-accuracy-bench.md.
"""

# Long module: one diagnostic with four modes over the same data and models.

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from replay.buffer import TransitionBuffer
from replay.mcap_file import read_recording
from replay.prediction_accuracy import (
    calibration_scales,
    model_picks,
    picks_from,
    prediction_blocks,
    recorded_episodes,
)
from replay.run_directory import RunDirectory
from rfqd_rt.config import (
    ConfigError,
    ExperimentConfig,
    ModelConfig,
    parse_config,
    parse_recorded_config,
)
from rfqd_rt.controller import GENOTYPE_DIM, PeriodicGaitController
from rfqd_rt.model import ProbabilisticEnsemble, TrainReport, Transitions, execution_transitions
from rfqd_rt.pose import euler_from_quaternion, euler_rates_from_body_rates
from rfqd_rt.qd import MapElites
from rfqd_rt.seeding import rng_for
from rfqd_rt.task import arc_fitness, descriptor
from scheduler.estimator import KalmanPoseEstimator, PoseEstimate
from scheduler.execution import ExecutionTrace, execute_controller
from scheduler.pose_tracking import RunFrame, RunFrameBody
from scheduler.runtime.clock import LoopClock, run_simulated
from scheduler.runtime.taskgroup import owned_tasks


def simulator_estimate(world: QuteeSimulation) -> PoseEstimate:
    """The body state in the estimator's terms, but the simulator's truth: world position
    and velocity, ZYX attitude and its rates (from the body's angular velocity)."""
    pose = world.base_pose()
    linear, angular_world = world.base_velocity()
    roll, pitch, yaw = euler_from_quaternion(pose.quaternion_xyzw)
    rotation = np.asarray(world.bullet.getMatrixFromQuaternion(pose.quaternion_xyzw)).reshape(3, 3)
    rates = euler_rates_from_body_rates(roll, pitch, rotation.T @ angular_world)
    return PoseEstimate(
        time_s=pose.time_s, position_m=tuple(pose.position_m), attitude_rad=(roll, pitch, yaw),
        linear_velocity_m_s=tuple(float(v) for v in linear),
        angular_velocity_rad_s=tuple(float(v) for v in rates), position_std_m=0.0,
        last_frame_s=pose.time_s,
    )  # fmt: skip


def _with_bodies(trace: ExecutionTrace, bodies: list[RunFrameBody]) -> np.ndarray:
    """The trace's states (ticks + 1, 37) with the body part replaced by ``bodies``."""
    states = trace.states.copy()
    for i, b in enumerate(bodies):
        roll, pitch, yaw = b.attitude_rad
        attitude = [np.cos(yaw), np.sin(yaw), roll, pitch]
        states[i, :13] = np.concatenate(
            [b.position_m, attitude, b.linear_velocity_m_s, b.angular_velocity_rad_s]
        )
    return states


def collect(
    config: ExperimentConfig, evaluations: int, seed: int, source: str, *, truth: bool = False
) -> list[dict]:
    """Executions: start state, genotype, transitions and measured descriptor.

    ``source`` "random": uniform genotypes; "map-elites": the genotypes a reset-free
    MAP-Elites run would try (random start, then Iso+LineDD offspring of its archive).
    ``truth``: each record also holds ``"truth"``, the same execution's record with the
    simulator's body states and descriptor in place of the estimator's, taken at the same
    moments (the run itself is unchanged: it still acts on the estimate).
    """
    # Long function: one simulated session whose closure keeps the estimated and true states.

    def record(genotype: np.ndarray, states: np.ndarray, bd: np.ndarray) -> dict:
        """One execution's record from its states at every tick (ticks + 1, 37)."""
        return {
            "genotype": genotype, "start_state": states[0], "descriptor": bd,
            "transitions": execution_transitions(
                states, genotype, config.controller, control_hz=config.robot.control_hz,
                step_hz=config.model.step_hz,
            ),
        }  # fmt: skip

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

                true_bodies: list[RunFrameBody] = []

                def body():
                    if truth:
                        true_bodies.append(frame.body(simulator_estimate(world)))
                    return frame.body(estimator.estimate(clock.now_s()))

                for _ in range(evaluations):
                    genotype = rng.random(24) if source == "random" else loop.ask()
                    start = frame.pose(estimator.estimate(clock.now_s()))
                    true_start = frame.pose(simulator_estimate(world)) if truth else None
                    true_bodies.clear()
                    trace = await execute_controller(
                        robot, PeriodicGaitController(genotype, config.controller), clock,
                        control_hz=config.robot.control_hz,
                        duration_s=config.controller.execution_s, observe_body=body,
                    )  # fmt: skip
                    end = frame.pose(estimator.estimate(clock.now_s()))
                    true_end = frame.pose(simulator_estimate(world)) if truth else None
                    bd = descriptor(start, end)
                    turn = end.relative_to(start).yaw_rad
                    loop.tell(genotype, arc_fitness(float(bd[0]), float(bd[1]), turn), bd, [turn])
                    records.append(record(genotype, trace.states, bd))
                    if true_start is not None and true_end is not None:
                        records[-1]["truth"] = record(
                            genotype, _with_bodies(trace, true_bodies),
                            descriptor(true_start, true_end),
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


def print_run_blocks(run: Path, block: int, window: int, min_picks: int) -> None:
    """Per block of a recorded run: the model's error on the controllers it chose, against
    its disagreement and against its expected error (the calibration's; replayed with
    ``window`` and ``min_picks`` for a recording made without it)."""
    episodes = recorded_episodes(run)
    scales = calibration_scales(episodes, window=window, min_picks=min_picks)
    recorded = scales is None
    blocks = prediction_blocks(episodes, block=block, scales=scales)
    source = "recorded" if recorded else f"replayed: window {window}, from {min_picks} picks"
    print(f"{run}: the model's picks (BSP and imagined homing), per block of {block} executions")
    print(f"expected error = disagreement x the calibration's factor ({source})")
    print("| executions | picks | median error (cm) | median disagreement (cm) | "
          "median error / disagreement | median predictive spread (cm) | median error / "
          "predictive spread | median expected error (cm) | median error / expected "
          "error |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for b in blocks:
        std, ratio = 100 * b.median_predicted_std_m, b.median_predictive_ratio
        print(f"| {b.first + 1}-{b.last + 1} | {b.picks} | {100 * b.median_error_m:.1f} | "
              f"{100 * b.median_disagreement_m:.1f} | {b.median_ratio:.2f} | {std:.1f} | "
              f"{ratio:.2f} | {100 * b.median_expected_error_m:.1f} | "
              f"{b.median_calibrated_ratio:.2f} |")  # fmt: skip
    if not blocks:
        print("(no execution chosen by the model in this run)")
        return
    # The figure: every pick from the 100th execution on, as one block.
    total = picks_from(episodes, 100, window=window, min_picks=min_picks)
    if total is not None:
        print(f"executions 100 on: {total.picks} picks, median error "
              f"{100 * total.median_error_m:.1f} cm, error / disagreement "
              f"{total.median_ratio:.2f}, error / expected error "
              f"{total.median_calibrated_ratio:.2f}")  # fmt: skip


@dataclass(frozen=True)
class RecordedLearning:
    """What a recorded run's model learned from: every execution's transitions (by episode
    index, in order) and, per model version, how many transitions it was trained on."""

    config: ExperimentConfig
    episodes: dict[int, dict]
    transitions: dict[int, Transitions]
    trained_on: dict[int, int]  # model version -> transitions

    @functools.cached_property
    def _all(self) -> Transitions:
        parts = list(self.transitions.values())
        return Transitions(
            *(np.concatenate([getattr(t, name) for t in parts])
              for name in ("states", "actions", "next_states"))
        )  # fmt: skip

    def data(self, rows: int) -> Transitions:
        """The first ``rows`` transitions in the order the run's buffer took them."""
        every = self._all  # concatenated once: a warm chain asks for it at every retraining
        return Transitions(every.states[:rows], every.actions[:rows], every.next_states[:rows])


def recorded_learning(run: Path) -> RecordedLearning:
    """A run folder's ``/episode``, ``/transitions`` and ``/model`` messages (all segments)."""
    directory = RunDirectory.existing(run)
    config = parse_recorded_config(directory.config_path.read_text(), source=str(run))
    episodes: dict[int, dict] = {}
    transitions: dict[int, Transitions] = {}
    trained_on: dict[int, int] = {}
    wanted = ("/episode", "/transitions", "/model")
    for segment in directory.segments():
        recording = read_recording(segment, keep=lambda k: k.endswith(wanted), attachments=False)
        for message in recording.messages:
            data = json.loads(message.data)
            if message.key.endswith("/model"):
                trained_on[int(data["version"])] = int(data["transitions"])
            elif message.key.endswith("/transitions"):
                if len(data["states"]):  # an execution cut short before its first model step
                    transitions[int(data["episode"])] = Transitions(
                        np.array(data["states"]), np.array(data["actions"]),
                        np.array(data["next_states"]),
                    )  # fmt: skip
            else:
                episodes[int(data["index"])] = data
    transitions = dict(sorted(transitions.items()))
    return RecordedLearning(config, episodes, transitions, trained_on)


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation of two (n,) arrays (no ties expected: continuous data)."""
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


@dataclass(frozen=True)
class DirectSurrogate:
    """An ensemble of MLPs from a controller's genotype straight to its descriptor: the
    surrogate a QD method without a dynamics model would use (SAIL's kind), trained on one
    example per execution where the dynamics model has one per step. Its predictions ignore
    the start state (the descriptor is in the start's frame, and the same controller run
    again lands within a median 2.1 cm)."""

    members: tuple[torch.nn.Module, ...]
    descriptor_mean: torch.Tensor  # (2,)
    descriptor_std: torch.Tensor  # (2,)

    def predict(self, genotypes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The members' mean descriptor (n, 2) of genotypes (n, 24) and their disagreement
        (n,): the RMS distance of the members' descriptors to that mean, as the dynamics
        model's (m)."""
        x = torch.as_tensor(np.asarray(genotypes), dtype=torch.float32)
        with torch.no_grad():
            each = torch.stack([m(x)[:, :2] for m in self.members])
        each = each * self.descriptor_std + self.descriptor_mean  # (members, n, 2)
        mean = each.mean(0)
        spread = ((each - mean) ** 2).sum(-1).mean(0).sqrt()
        return mean.numpy().astype(np.float64), spread.numpy().astype(np.float64)


def train_direct_surrogate(
    genotypes: np.ndarray, descriptors: np.ndarray, seed: int, *, members: int = 5,
    hidden_units: int = 64, epochs: int = 300,
) -> DirectSurrogate:  # fmt: skip
    """A :class:`DirectSurrogate` fitted to executions: genotypes (m, 24), their measured
    descriptors (m, 2). Each member: two hidden layers, a Gaussian NLL on the normalised
    descriptor, one bootstrap resample, full-batch Adam (lr 3e-3, weight decay 1e-4).

    Raises:
        ValueError: fewer than 2 executions, or shapes that do not match.
    """
    genotypes = np.asarray(genotypes, dtype=np.float32)
    descriptors = np.asarray(descriptors, dtype=np.float32)
    if len(genotypes) < 2 or descriptors.shape != (len(genotypes), 2):
        raise ValueError(
            f"direct surrogate: {len(genotypes)} genotypes and descriptors of shape "
            f"{descriptors.shape}: needs at least 2 executions, descriptors (m, 2)"
        )
    generator = torch.Generator().manual_seed(seed)
    x, y = torch.from_numpy(genotypes), torch.from_numpy(descriptors)
    mean, std = y.mean(0), y.std(0) + 1e-6
    y = (y - mean) / std
    nets = []
    for _ in range(members):
        rows = torch.randint(0, len(x), (len(x),), generator=generator)
        torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
        net = torch.nn.Sequential(
            torch.nn.Linear(x.shape[1], hidden_units), torch.nn.SiLU(),
            torch.nn.Linear(hidden_units, hidden_units), torch.nn.SiLU(),
            torch.nn.Linear(hidden_units, 4),
        )  # fmt: skip
        optimiser = torch.optim.Adam(net.parameters(), lr=3e-3, weight_decay=1e-4)
        for _ in range(epochs):
            out = net(x[rows])
            log_var = out[:, 2:].clamp(-8.0, 4.0)
            loss = (((out[:, :2] - y[rows]) ** 2) * torch.exp(-log_var) + log_var).mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        nets.append(net.eval())
    return DirectSurrogate(tuple(nets), mean, std)


def overridden_model(model: ModelConfig, overrides: Sequence[str]) -> ModelConfig:
    """``model`` with ``model.KEY=VALUE`` overrides, typed and checked as a config's.

    Raises:
        ValueError: an override is not of a ``model.`` key, or its value is not allowed.
    """
    keys = []
    for override in overrides:
        name = override.split("=", 1)[0].strip()
        if not name.startswith("model."):
            raise ValueError(f"--set {override}: only model.KEY=VALUE here")
        keys.append(name.removeprefix("model."))
    if not keys:
        return model
    try:
        parsed = parse_config("", list(overrides)).model
    except ConfigError as err:
        raise ValueError(str(err)) from None
    return dataclasses.replace(model, **{k: getattr(parsed, k) for k in keys})


def judge_independently(
    learning: RecordedLearning,
    at: int,
    horizon: int,
    seeds: list[int],
    warm_chain: int = 0,
    *,
    direct: bool = False,
    model_overrides: Sequence[str] = (),
) -> list[dict]:
    """The run's model on its own picks against ensembles that did not choose them.

    The model live at execution ``at`` (0-based) was trained on the first T transitions;
    ensembles are trained afresh on the same T (one per seed in ``seeds``; with
    ``warm_chain`` > 0 one more, trained from scratch on the data of execution ``at -
    warm_chain`` and retrained warm every ``model.retrain_every`` executions up to ``at``,
    as a run does) and judged, rolled out from each pick's real start state, on the model
    picks of executions ``at`` to ``at + horizon - 1``; so are the run's own predictions,
    overall and on the picks of the versions trained on about the same data (the live one
    and the next three). With ``direct``, one more judge: a :class:`DirectSurrogate`
    trained on the descriptors of the executions before ``at`` that ran to the end.
    ``model_overrides`` (``model.KEY=VALUE``) change the fresh ensembles' model config
    from the run's, e.g. to judge another training on the same data and picks.

    Returns:
        One dict per judge: ``name``, ``picks``, ``error_m``, ``disagreement_m``, ``ratio``
        (medians) and ``rank_correlation`` (of disagreement and error, over the picks);
        the run's rows also on ``near`` (the picks of the four versions).

    Raises:
        ValueError: no model live at ``at``, or no pick in the horizon (or, with
            ``direct``, fewer than 2 completed executions before ``at``).
    """
    # Long function: the run's, the fresh, the warm and the direct judges of the same picks.
    if at not in learning.episodes:
        raise ValueError(f"execution {at}: not in the recording (0-{max(learning.episodes)})")
    version = int(learning.episodes[at]["model_version"])
    if version not in learning.trained_on:
        raise ValueError(f"execution {at}: no model was live (version {version})")
    picks = [
        e for e in model_picks(learning.episodes[i] for i in sorted(learning.episodes))
        if at <= int(e["index"]) < at + horizon and int(e["index"]) in learning.transitions
    ]  # fmt: skip
    if not picks:
        raise ValueError(f"executions {at}-{at + horizon - 1}: no model pick to judge")
    starts = np.stack([learning.transitions[int(e["index"])].states[0] for e in picks])
    genotypes = np.stack([np.asarray(e["genotype"]) for e in picks])
    truth = np.stack([np.asarray(e["descriptor_m"]) for e in picks])

    def row(name: str, error: np.ndarray, disagreement: np.ndarray) -> dict:
        return {
            "name": name, "picks": len(error), "error_m": float(np.median(error)),
            "disagreement_m": float(np.median(disagreement)),
            "ratio": float(np.median(error / np.maximum(disagreement, 1e-9))),
            "rank_correlation": rank_correlation(disagreement, error),
        }  # fmt: skip

    recorded = np.linalg.norm(
        truth - np.stack([e["predicted_descriptor_m"] for e in picks]), axis=1
    )
    spread = np.array([float(e["disagreement_m"]) for e in picks])
    versions = np.array([int(e["model_version"]) for e in picks])
    near = versions <= version + 3
    rows = [row(f"the run's models (v{version} on)", recorded, spread)]
    rows[0]["near"] = row(f"v{version}-v{version + 3}", recorded[near], spread[near])
    config = learning.config

    def judged(name: str, model: ProbabilisticEnsemble) -> dict:
        rollout = model.rollout(starts, genotypes)
        error = np.linalg.norm(rollout.descriptors - truth, axis=1)
        result = row(name, error, rollout.disagreement)
        result["near"] = row(name, error[near], rollout.disagreement[near])
        return result

    rows_trained = learning.trained_on[version]
    fresh = overridden_model(config.model, model_overrides)
    for seed in seeds:
        model = ProbabilisticEnsemble(
            fresh, config.controller, control_hz=config.robot.control_hz, seed=seed
        )
        report = model.train(learning.data(rows_trained), rng_for(seed, "training"))
        rows.append(judged(f"afresh, seed {seed} ({report.epochs} epochs)", model))
    if warm_chain > 0:
        counts = np.cumsum([len(t.states) for t in learning.transitions.values()])
        indices = np.array(list(learning.transitions))
        model = ProbabilisticEnsemble(
            config.model, config.controller, control_hz=config.robot.control_hz, seed=100
        )
        rng = rng_for(100, "training")
        for upto in range(max(at - warm_chain, 1), at + 1, config.model.retrain_every):
            rows_upto = int(counts[max(np.searchsorted(indices, upto) - 1, 0)])
            model.train(learning.data(rows_upto), rng)
        rows.append(judged(f"warm from execution {max(at - warm_chain, 1)}", model))
    if direct:
        before = [
            e for i, e in sorted(learning.episodes.items())
            if i < at and e["outcome"] == "completed" and e.get("descriptor_m") is not None
        ]  # fmt: skip
        surrogate = train_direct_surrogate(  # too few: its one-line error names how many
            np.array([e["genotype"] for e in before]).reshape(-1, GENOTYPE_DIM),
            np.array([e["descriptor_m"] for e in before]).reshape(-1, 2),
            seed=seeds[0] if seeds else 0,
        )
        predicted, spread = surrogate.predict(genotypes)
        error = np.linalg.norm(predicted - truth, axis=1)
        result = row(f"direct genotype -> descriptor ({len(before)} executions)", error, spread)
        result["near"] = row(result["name"], error[near], spread[near])
        rows.append(result)
    return rows


def print_independent(
    run: Path,
    at: int,
    horizon: int,
    seeds: list[int],
    warm_chain: int,
    direct: bool = False,
    model_overrides: Sequence[str] = (),
) -> None:
    """:func:`judge_independently` as a table."""
    rows = judge_independently(
        recorded_learning(run), at, horizon, seeds, warm_chain, direct=direct,
        model_overrides=model_overrides,
    )  # fmt: skip
    if model_overrides:
        print(f"fresh ensembles with {' '.join(model_overrides)}")
    print(f"{run}: the model picks of executions {at + 1}-{at + horizon}, judged by the run's "
          "models and by ensembles trained on the data of the model live at the first")  # fmt: skip
    print("| judge | picks | median error (cm) | median disagreement (cm) | error / "
          "disagreement | rank correlation | same, on the picks of the 4 versions: error, "
          "disagreement, ratio |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        n = r["near"]
        print(f"| {r['name']} | {r['picks']} | {100 * r['error_m']:.1f} | "
              f"{100 * r['disagreement_m']:.1f} | {r['ratio']:.2f} | "
              f"{r['rank_correlation']:.2f} | {100 * n['error_m']:.1f}, "
              f"{100 * n['disagreement_m']:.1f}, {n['ratio']:.2f} "
              f"({n['picks']} picks) |")  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=300)
    parser.add_argument("--test", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--genotypes", choices=["map-elites", "random"], default="map-elites",
        help="which controllers: those a MAP-Elites run tries (default), or uniform random",
    )  # fmt: skip
    parser.add_argument(
        "--states", choices=["estimated", "truth"], default="estimated",
        help="what the model trains on and is judged by: the estimator's states and "
        "descriptors (default, as in a run) or the simulator's, of the same executions",
    )  # fmt: skip
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument(
        "--data", type=Path,
        help="npz of collected executions (of --states): read if it exists, else written",
    )  # fmt: skip
    parser.add_argument(
        "--run", type=Path, metavar="RUN_DIR",
        help="instead: the error on a recorded run's own picks (the BSP's), per block",
    )  # fmt: skip
    parser.add_argument("--block", type=int, default=30, help="executions per block (--run)")
    defaults = parse_config("").imagination
    parser.add_argument(
        "--calibration-window", type=int, default=max(defaults.calibration_window, 1),
        help="--run, a recording made without the calibration: replay it with this window "
        "(default: imagination.calibration_window's)",
    )  # fmt: skip
    parser.add_argument(
        "--diagnose", action="store_true", help="also where the error comes from (above)"
    )
    parser.add_argument(
        "--independent-at", type=int, metavar="K",
        help="with --run: judge the picks of executions K+1.. by ensembles trained afresh on "
        "the data of the model live at execution K+1 (the selection's effect, above)",
    )  # fmt: skip
    parser.add_argument(
        "--horizon", type=int, default=200, help="--independent-at: picks of this many executions"
    )
    parser.add_argument(
        "--seeds", type=int, nargs="*", default=[0],
        help="--independent-at: one ensemble per seed (none: only the run's and --direct)",
    )  # fmt: skip
    parser.add_argument(
        "--direct", action="store_true",
        help="--independent-at: also a surrogate from genotype straight to descriptor, "
        "trained on the executions before K (above)",
    )  # fmt: skip
    parser.add_argument(
        "--warm-chain",
        type=int,
        default=0,
        metavar="N",
        help="--independent-at: also one trained from N executions earlier and retrained "
        "warm every model.retrain_every executions (as a run)",
    )
    return parser


def main() -> None:
    parser = _parser()
    args = parser.parse_args()
    defaults = parse_config("").imagination
    if args.run is not None:
        if args.independent_at is not None:
            if args.independent_at < 0 or args.horizon < 1 or args.warm_chain < 0:
                parser.error("--independent-at >= 0, --horizon >= 1, --warm-chain >= 0")
            try:
                print_independent(
                    args.run,
                    args.independent_at,
                    args.horizon,
                    args.seeds,
                    args.warm_chain,
                    direct=args.direct,
                    model_overrides=args.overrides,
                )
            except ValueError as err:
                parser.exit(2, f"model_accuracy: {err}\n")
            return
        if args.block < 1 or args.calibration_window < 1:
            parser.error("--block and --calibration-window must be at least 1")
        print_run_blocks(
            args.run, args.block, args.calibration_window, defaults.calibration_min_picks
        )
        return
    _offline(args)


def _offline(args: argparse.Namespace) -> None:
    """The error on unseen controllers of executions collected (or read) offline."""
    config = parse_config("", args.overrides)
    t0 = time.perf_counter()
    if args.data and args.data.exists():
        records = load_records(args.data)
        print(f"read {len(records)} executions from {args.data}")
    else:
        truth = args.states == "truth"
        records = collect(config, args.evaluations, args.seed, args.genotypes, truth=truth)
        print(f"collected {len(records)} executions in {time.perf_counter() - t0:.0f} s")
        if truth:
            estimated = np.stack([r["descriptor"] for r in records])
            records = [r["truth"] for r in records]
            gap = np.linalg.norm(estimated - np.stack([r["descriptor"] for r in records]), axis=1)
            print(f"estimated vs true descriptors: median {100 * np.median(gap):.1f} cm, "
                  f"largest {100 * gap.max():.1f} cm")  # fmt: skip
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
