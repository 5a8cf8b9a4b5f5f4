"""scheduler.protocol.conversions: every conversion pair round-trips, field for field."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rfqd_rt import messages as msg
from rfqd_rt.algorithm import Context
from rfqd_rt.archive_replica import ArchiveDelta
from rfqd_rt.imagination import Candidates
from rfqd_rt.learning import Selection
from rfqd_rt.pose import Pose2D
from rfqd_rt.qd import REAL_EXTRAS
from scheduler.protocol import learner as proto
from scheduler.protocol.conversions import (
    candidates_block,
    candidates_from_block,
    delta_from_message,
    delta_message,
    empty_candidates,
    select_outcome,
    selection_from_outcome,
)


def assert_same_fields(a: object, b: object) -> None:
    """Every dataclass field of ``a`` equals ``b``'s (arrays by value and shape)."""
    for field in dataclasses.fields(a):  # type: ignore[arg-type]
        left, right = getattr(a, field.name), getattr(b, field.name)
        if isinstance(left, np.ndarray):
            assert isinstance(right, np.ndarray), field.name
            assert left.shape == right.shape, field.name
            np.testing.assert_array_equal(left, right, err_msg=field.name)
        else:
            assert left == right, field.name


def candidates(n: int, *, with_std: bool) -> Candidates:
    rng = np.random.default_rng(n)
    return Candidates(
        ids=np.arange(n, dtype=np.int64) + 7, genotypes=rng.random((n, 24)),
        descriptors=rng.normal(size=(n, 2)), fitness=-rng.random(n),
        heading_change=rng.normal(size=n), disagreement=rng.random(n),
        predicted_std=rng.random(n) + 1.0 if with_std else None,
    )  # fmt: skip


@pytest.mark.parametrize(("n", "with_std"), [(5, True), (3, False), (0, False)])
def test_candidates_round_trip_through_json(n: int, with_std: bool) -> None:
    original = candidates(n, with_std=with_std)
    block = proto.CandidatesBlock.model_validate_json(candidates_block(original).model_dump_json())
    assert_same_fields(original, candidates_from_block(block))


def test_no_candidates_have_every_shape_of_candidates() -> None:
    empty = empty_candidates()
    assert_same_fields(empty, candidates_from_block(candidates_block(empty)))
    assert empty.genotypes.shape == (0, 24)
    assert empty.descriptors.shape == (0, 2)


def test_a_selection_round_trips_chosen_or_not() -> None:
    chosen = Selection(
        offered=12, safe=9, candidate_id=4, genotype=np.linspace(0.0, 1.0, 24),
        predicted_descriptor=np.array([0.12, -0.3]), predicted_fitness=-0.4,
        disagreement=0.05, predicted_std=0.08, exploration=0.7, is_safe=True,
    )  # fmt: skip
    nothing = Selection(offered=12, safe=0)
    for selection in (chosen, nothing):
        outcome = proto.SelectOutcome.model_validate_json(
            select_outcome(selection).model_dump_json()
        )
        back = selection_from_outcome(outcome)
        assert back is not None
        assert_same_fields(selection, back)
    assert selection_from_outcome(proto.ImagineOutcome(rolled_out=3)) is None


def test_an_archive_delta_round_trips() -> None:
    rng = np.random.default_rng(3)
    delta = ArchiveDelta(
        removed_ids=np.array([2, 5], dtype=np.int64), ids=np.array([9, 11], dtype=np.int64),
        genotypes=rng.random((2, 24)), fitnesses=-rng.random(2),
        descriptors=rng.normal(size=(2, 2)), extras=rng.normal(size=(2, len(REAL_EXTRAS))),
        size=40,
    )  # fmt: skip
    message = proto.ArchiveDeltaMessage.model_validate_json(delta_message(delta).model_dump_json())
    assert_same_fields(delta, delta_from_message(message))


def test_the_pose_a_job_carries_is_the_contexts() -> None:
    from rfqd_rt.messages import pose_message  # the one conversion of a pose

    context = Context(pose=Pose2D(0.25, -0.5, 1.25), state=np.zeros(37))
    assert pose_message(context.pose) == msg.PoseMessage(x_m=0.25, y_m=-0.5, yaw_rad=1.25)


def test_a_tip_check_carries_at_most_the_homing_choices_first_steps() -> None:
    from pydantic import ValidationError

    from rfqd_rt.recovery import MAX_FIRST_STEPS

    state = [0.0] * 37
    job = proto.TipCheckJob(state=state, genotypes=[[0.5] * 24] * MAX_FIRST_STEPS)
    wire = proto.LearnerJobMessage(session="s", seq=1, job=job)
    assert proto.LearnerJobMessage.model_validate_json(wire.model_dump_json()).job == job
    with pytest.raises(ValidationError, match="at most 256 items"):
        proto.TipCheckJob(state=state, genotypes=[[0.5] * 24] * (MAX_FIRST_STEPS + 1))
    with pytest.raises(ValidationError):
        proto.TipCheckJob(state=state, genotypes=[[0.5] * 23])  # not a genotype


def test_every_job_kind_has_a_handler_on_the_node() -> None:
    import typing

    from scheduler.learner.node import JOB_HANDLERS, LearnerNode

    kinds = set(typing.get_args(typing.get_args(proto.LearnerJob)[0]))
    assert set(JOB_HANDLERS) == kinds - {proto.TrainJob}  # a retraining: the training worker
    assert all(callable(getattr(LearnerNode, name, None)) for name in JOB_HANDLERS.values())
