"""scheduler.learner: training in another process and imagination on a thread, while the
loop keeps its ticks (simulated clock: the loop never waits on the wall clock itself)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
import safetensors.torch
import torch

from replay.buffer import TransitionBuffer
from rfqd_rt.algorithm import RFQD, Context, Outcome, run_training_job
from rfqd_rt.config import parse_config
from rfqd_rt.controller import GENOTYPE_DIM
from rfqd_rt.pose import Pose2D
from scheduler.clock import LoopClock, TimeOnlyWorld, run_simulated
from scheduler.learner import ConcurrentLearner

SMALL = [
    "model.hidden_units=64", "model.max_epochs=5", "imagination.batch_size=32",
    "qd.initial_random=1",
]  # fmt: skip


def past_the_random_start(config) -> RFQD:
    algorithm = RFQD(config)
    rng = np.random.default_rng(0)
    for _ in range(3):
        plan = algorithm.ask(Context(pose=Pose2D(0.0, 0.0, 0.0), state=np.zeros(37)))
        d = rng.uniform(-0.2, 0.2, size=2)
        algorithm.tell(plan, Outcome(fitness=-1.0, descriptor=d, heading_change_rad=0.0))
    return algorithm


def test_the_loop_keeps_ticking_while_the_model_trains(robot_transitions) -> None:
    config = parse_config("", SMALL)
    algorithm = past_the_random_start(config)
    assert algorithm.training_due()
    buffer = TransitionBuffer(10_000)
    buffer.add(robot_transitions, execution=0)
    trained = []
    imagined = []
    ticks_before_trained: list[int] = []

    async def main() -> int:
        learner = ConcurrentLearner(
            algorithm=algorithm, buffer=buffer, reference_state=lambda: robot_transitions.states[0],
            on_trained=trained.append, on_imagined=imagined.append,
        )  # fmt: skip
        task = asyncio.create_task(learner.run())
        ticks = 0
        async for _ in LoopClock().ticks(1.0 / 50.0):
            ticks += 1
            if trained and not ticks_before_trained:
                ticks_before_trained.append(ticks)
            if len(imagined) >= 3:
                break
        task.cancel()
        await learner.close()
        return ticks

    run_simulated(main, TimeOnlyWorld())
    # The control loop went on at 50 Hz (simulated) the whole time the process trained.
    assert ticks_before_trained[0] > 10
    assert len(trained) == 1
    assert trained[0].transitions == len(robot_transitions.states)
    assert algorithm.model.version == 1
    assert algorithm.imagination.model_version == 1  # re-synced on the new model
    assert algorithm.imagination.imagined_evaluations >= 3 * 32
    assert not algorithm.training_due()


def test_a_training_job_is_the_same_wherever_it_runs(robot_transitions) -> None:
    config = parse_config("", SMALL)
    a = past_the_random_start(config)
    b = past_the_random_start(config)
    job_a = a.training_job(robot_transitions)
    job_b = b.training_job(robot_transitions)
    assert job_a.seed == job_b.seed
    result_a = run_training_job(config, job_a)
    result_b = run_training_job(config, job_b)
    tensors_a = safetensors.torch.load(result_a.weights)
    tensors_b = safetensors.torch.load(result_b.weights)
    assert tensors_a.keys() == tensors_b.keys()
    for name, tensor in tensors_a.items():
        assert torch.equal(tensor, tensors_b[name]), name
    a.adopt(result_a, robot_transitions.states[0])
    assert a.model.version == 1
    assert a.trained_at == 3


def test_ask_and_tell_through_the_learner() -> None:
    config = parse_config("", SMALL)
    algorithm = RFQD(config)
    buffer = TransitionBuffer(10)

    async def main() -> tuple:
        learner = ConcurrentLearner(
            algorithm=algorithm, buffer=buffer, reference_state=lambda: np.zeros(37)
        )
        plan = await learner.ask(Context(pose=Pose2D(0.0, 0.0, 0.0), state=np.zeros(37)))
        told = await learner.tell(
            plan, Outcome(fitness=-0.5, descriptor=np.array([0.1, 0.0]), heading_change_rad=0.0)
        )
        await learner.close()
        return plan, told

    plan, told = run_simulated(main, TimeOnlyWorld())
    assert plan.genotype.shape == (GENOTYPE_DIM,)
    assert told.verdict.status.value == "added"
    assert algorithm.evaluations == 1


@pytest.mark.slow
def test_a_concurrent_rfqd_session_learns_while_it_walks() -> None:
    from test_session import SHORT_RFQD, session

    # Concurrently at full speed, what happens depends on how fast this machine trains and
    # imagines against a world that does not wait: a small model and small batches keep
    # the learner up with it, and zones too wide to leave keep any trajectory going for 40
    # evaluations (staying inside the paper's zones is test_session's sequential test).
    overrides = [o for o in SHORT_RFQD if not o.startswith("run.schedule")]
    config = parse_config(
        "",
        [
            *overrides, "run.schedule=concurrent", "model.hidden_units=64",
            "model.max_epochs=10", "imagination.batch_size=32",
            "zones.exploration_radius_m=2", "zones.recovery_radius_m=3",
        ],
    )  # fmt: skip
    summary, reports, _ = session(config)
    assert summary.evaluations == 40
    assert summary.model_version >= 2
    assert summary.imagined_evaluations > 0
    assert "bsp" in {r.plan.reason for r in reports}
