"""rfqd_rt.learning and rfqd_rt.archive_replica: the model side apart from the real side."""

from __future__ import annotations

import numpy as np
import pytest

from rfqd_rt.algorithm import RFQD, Context, Outcome, SelectionRequest
from rfqd_rt.archive_replica import ArchiveDeltaTracker, ArchiveReplica, ReplicaError
from rfqd_rt.compute_cost import (
    selection_cost_s,
    slice_cost_s,
    trained_transitions,
    training_cost_s,
)
from rfqd_rt.config import parse_config
from rfqd_rt.imagination import Candidates
from rfqd_rt.learning import ModelLearner, select_candidate
from rfqd_rt.pose import Pose2D
from rfqd_rt.qd import make_archive
from rfqd_rt.recovery import Mode, update_controller

SMALL = [
    "model.hidden_units=32", "model.max_epochs=3", "imagination.batch_size=32",
    "qd.initial_random=3",
]  # fmt: skip


def test_a_mirror_fed_by_deltas_equals_the_archive_through_adds_replacements_and_updates() -> None:
    config = parse_config("")
    archive = make_archive(config)
    tracker = ArchiveDeltaTracker()
    replica = ArchiveReplica.like(archive)
    replica.apply(tracker.full(archive))
    rng = np.random.default_rng(3)
    for step in range(400):
        if step % 7 == 0 and len(archive):  # a recovery's controller update: moves, may go
            update_controller(archive, int(rng.integers(len(archive))), -rng.random(),
                              rng.uniform(-0.3, 0.3, 2), 0.1, alpha=0.8)  # fmt: skip
        else:
            archive.add(rng.random(24), -rng.random(), rng.uniform(-0.3, 0.3, 2), np.zeros(1))
        replica.apply(tracker.delta(archive))
        order = np.argsort(archive.ids)
        np.testing.assert_array_equal(replica.ids, archive.ids[order])
        np.testing.assert_array_equal(replica.genotypes, archive.genotypes[order])
        np.testing.assert_array_equal(replica.descriptors, archive.descriptors[order])
        np.testing.assert_array_equal(replica.extras, archive.extras[order])
    queries = rng.uniform(-0.3, 0.3, (50, 2))
    np.testing.assert_allclose(replica.novelty(queries), archive.novelty(queries))


def test_a_lost_delta_is_noticed_not_applied() -> None:
    config = parse_config("")
    archive = make_archive(config)
    tracker = ArchiveDeltaTracker()
    replica = ArchiveReplica.like(archive)
    replica.apply(tracker.full(archive))
    for x in (0.0, 0.2):
        archive.add(np.full(24, 0.5), -1.0, np.array([x, 0.0]), np.zeros(1))
        lost = tracker.delta(archive)  # never applied
    archive.add(np.full(24, 0.4), -1.0, np.array([0.0, 0.2]), np.zeros(1))
    with pytest.raises(ReplicaError, match="re-sync needed"):
        replica.apply(tracker.delta(archive))
    assert len(replica) == 0  # unchanged
    assert lost.size == 2


def candidates(descriptors, disagreement=None) -> Candidates:  # type: ignore[no-untyped-def]
    d = np.asarray(descriptors, dtype=np.float64)
    n = len(d)
    return Candidates(
        ids=np.arange(n), genotypes=np.repeat(np.arange(n)[:, None] / max(n, 1), 24, axis=1),
        descriptors=d, fitness=-np.ones(n), heading_change=np.zeros(n),
        disagreement=np.zeros(n) if disagreement is None else np.asarray(disagreement),
    )  # fmt: skip


def test_selection_prefers_novel_safe_candidates_and_discounts_disagreement() -> None:
    config = parse_config("")
    pool = candidates([[0.05, 0.0], [0.15, 0.0], [0.6, 0.0], [0.15, 0.01]], [0.0, 0.0, 0.0, 0.2])
    novelty = lambda d: np.abs(d[:, 0])  # noqa: E731 - farther along x is more novel
    s = select_candidate(config, Pose2D(0.0, 0.0, 0.0), pool, novelty=novelty)
    # The 0.6 m one ends outside r - beta (unsafe); the 0.15 m ones are equally novel, but the
    # second is uncertain: the first wins.
    assert (s.candidate_id, s.is_safe, s.offered, s.safe) == (1, True, 4, 3)
    home = select_candidate(config, Pose2D(0.3, 0.0, np.pi), pool, novelty=novelty,
                            purpose="home")  # fmt: skip
    assert home.candidate_id == 1  # turned back towards the centre, 0.15 m lands nearest it
    none = select_candidate(config, Pose2D(0.0, 0.0, 0.0), candidates(np.empty((0, 2))),
                            novelty=novelty)  # fmt: skip
    assert (none.chosen, none.offered) == (False, 0)


def test_the_shortlist_is_re_predicted_before_the_choice() -> None:
    config = parse_config("", ["imagination.shortlist=2"])
    pool = candidates([[0.05, 0.0], [0.1, 0.0], [0.15, 0.0]])
    asked = []

    def repredict(positions: np.ndarray) -> Candidates:
        asked.append(positions.tolist())
        fresh = pool.take(positions)  # from the real state the most novel one goes too far
        return Candidates(fresh.ids, fresh.genotypes, fresh.descriptors * [[1.0], [9.0]],
                          fresh.fitness, fresh.heading_change, fresh.disagreement)  # fmt: skip

    s = select_candidate(config, Pose2D(0.0, 0.0, 0.0), pool, novelty=lambda d: d[:, 0],
                         repredict=repredict)  # fmt: skip
    assert asked == [[2, 1]]
    assert s.candidate_id == 2


def test_when_every_shortlisted_candidate_is_now_predicted_to_tip_none_is_chosen() -> None:
    config = parse_config("", ["imagination.shortlist=2"])
    pool = candidates([[0.05, 0.0], [0.1, 0.0], [0.15, 0.0]])
    s = select_candidate(config, Pose2D(0.0, 0.0, 0.0), pool, novelty=lambda d: d[:, 0],
                         repredict=lambda positions: pool.take(positions[:0]))  # fmt: skip
    assert (s.chosen, s.offered, s.safe) == (False, 3, 0)


def test_the_real_side_asks_for_the_bsp_once_a_model_is_live() -> None:
    config = parse_config("", SMALL)
    algorithm = RFQD(config)
    context = Context(pose=Pose2D(0.0, 0.0, 0.0), state=np.zeros(37))
    for i in range(3):
        plan = algorithm.plan(context)
        assert plan.reason == "random start"  # type: ignore[union-attr]
        algorithm.tell(plan, Outcome(-1.0, np.array([0.05 * i, 0.0]), 0.0))  # type: ignore[arg-type]
    assert algorithm.plan(context).reason == "variation"  # type: ignore[union-attr]
    algorithm.model_adopted(1, trained_at=3)
    assert algorithm.plan(context) == SelectionRequest("explore")
    # No candidate yet (a model just adopted): explore as MAP-Elites does, never recover.
    plan = algorithm.complete(context, SelectionRequest("explore"), None)
    assert (plan.mode, plan.reason) == (Mode.EXPLORE, "no candidate: variation")  # type: ignore[union-attr]


def test_a_local_learner_trains_imagines_and_selects(robot_transitions) -> None:
    config = parse_config("", SMALL)
    real = make_archive(config)
    rng = np.random.default_rng(0)
    for _ in range(20):
        real.add(rng.random(24), -rng.random(), rng.uniform(-0.2, 0.2, 2), np.zeros(1))
    learner = ModelLearner(config, lambda: real)
    job = learner.training_job(robot_transitions, seed=7, trained_at=3)
    from rfqd_rt.learning import run_training_job

    epochs = []
    result = run_training_job(config, job, on_epoch=lambda e, nll: epochs.append(e))
    assert epochs == list(range(1, result.report.epochs + 1))
    learner.adopt(result.weights, robot_transitions.states[0])
    elites = len(real)
    assert learner.ready
    assert learner.imagination.pending == elites
    assert learner.imagine(2) == elites + 32  # the real elites re-predicted first, then offspring
    s = learner.select(Pose2D(0.0, 0.0, 0.0), robot_transitions.states[0])
    assert s.chosen
    assert s.offered == len(learner.imagination.candidates())
    # The pick carries its predictive spread, at least its disagreement; so does the
    # shortlist the learner node sends its daemon (over the bus, and as fallback bytes).
    assert s.predicted_std is not None
    assert s.disagreement is not None
    assert s.predicted_std >= s.disagreement
    from scheduler.protocol.conversions import candidates_block, candidates_from_block
    from scheduler.protocol.payloads import pack_candidates, unpack_candidates

    pool = learner.shortlist(Pose2D(0.0, 0.0, 0.0), robot_transitions.states[0])
    assert pool.predicted_std is not None
    np.testing.assert_array_equal(
        candidates_from_block(candidates_block(pool)).predicted_std, pool.predicted_std
    )
    unpacked, _ = unpack_candidates(pack_candidates(pool, session="s", model_version=1))
    np.testing.assert_array_equal(unpacked.predicted_std, pool.predicted_std)


def test_the_cost_model() -> None:
    costs = ["learner.train_s_per_sample_epoch=1e-5", "learner.rollout_s_per_call=0.01",
             "learner.rollout_s_per_candidate=0.001", "learner.job_overhead_s=0.002",
             "imagination.batch_size=100", "imagination.shortlist=10"]  # fmt: skip
    config = parse_config("", [*costs, "model.mirror_augment=false"])
    assert training_cost_s(config, transitions=1000, epochs=20) == pytest.approx(0.202)
    assert slice_cost_s(config) == pytest.approx(0.112)
    assert selection_cost_s(config) == pytest.approx(0.022)
    # Mirror images double what every epoch runs over, and so the charge.
    mirrored = parse_config("", [*costs, "model.mirror_augment=true"])
    assert training_cost_s(mirrored, transitions=1000, epochs=20) == pytest.approx(0.402)
    # Quarter turns too: all 8 of the square's images (4 without the replica).
    both = parse_config("", [*costs, "model.mirror_augment=true", "model.turn_augment=true"])
    assert training_cost_s(both, transitions=1000, epochs=20) == pytest.approx(1.602)
    turns = parse_config("", [*costs, "model.mirror_augment=false", "model.turn_augment=true"])
    assert training_cost_s(turns, transitions=1000, epochs=20) == pytest.approx(0.802)
    # All 8 drawn 2 images' worth per epoch: the mirror images' charge.
    drawn = parse_config("", [*costs, "model.turn_augment=true", "model.images_per_epoch=2"])
    assert training_cost_s(drawn, transitions=1000, epochs=20) == pytest.approx(0.402)
    assert trained_transitions(drawn, 1000) == 2000
    assert slice_cost_s(mirrored) == slice_cost_s(config)
