"""rfqd_rt.algorithm: the variants' decisions, training and the controller update."""

from __future__ import annotations

import numpy as np
import pytest

from rfqd_rt.algorithm import (
    RFQD,
    VARIANTS,
    Context,
    Outcome,
    Plan,
    SelectionRequest,
    TipCheckRequest,
)
from rfqd_rt.config import parse_config
from rfqd_rt.pose import Pose2D
from rfqd_rt.recovery import Mode
from rfqd_rt.symmetry import GAIT_IMAGES, image_genotypes

SMALL = ["model.hidden_units=64", "model.max_epochs=20", "imagination.batch_size=64"]
CENTRE = Pose2D(0.0, 0.0, 0.0)


def algorithm(variant: str) -> RFQD:
    return RFQD(parse_config("", [*SMALL, f"run.variant={variant}"]))


def context(pose: Pose2D, state: np.ndarray | None = None) -> Context:
    return Context(pose=pose, state=np.zeros(37) if state is None else state)


def run_random_start(alg: RFQD, robot_transitions) -> None:
    rng = np.random.default_rng(0)
    for i in range(10):
        plan = alg.ask(context(CENTRE, robot_transitions.states[i]))
        assert (plan.mode, plan.reason) == (Mode.EXPLORE, "random start")
        alg.tell(
            plan,
            Outcome(
                fitness=-rng.random(),
                descriptor=rng.uniform(-0.25, 0.25, 2),
                heading_change_rad=rng.uniform(-1, 1),
            ),
        )


def test_variant_table() -> None:
    assert set(VARIANTS) == {
        "rfqd", "no-da", "no-recovery", "map-elites", "random", "random-recovery"
    }  # fmt: skip
    table = {name: (v.uses_model, v.uses_recovery) for name, v in VARIANTS.items()}
    assert table["rfqd"] == (True, True)
    assert table["no-da"] == (False, True)
    assert table["no-recovery"] == (True, False)
    assert table["map-elites"] == (False, False)
    assert table["random"] == (False, False)
    assert table["random-recovery"] == (False, True)
    with pytest.raises(ValueError, match="variant 'best'"):
        RFQD(parse_config("", SMALL), variant="best")


def test_map_elites_explores_by_variation_and_never_recovers(robot_transitions) -> None:
    alg = algorithm("map-elites")
    run_random_start(alg, robot_transitions)
    assert not alg.training_due()
    plan = alg.ask(context(Pose2D(0.6, 0.0, 0.0)))  # in the recovery ring
    assert (plan.mode, plan.reason) == (Mode.EXPLORE, "variation")


def test_rfqd_trains_imagines_and_selects_safely(robot_transitions) -> None:
    alg = algorithm("rfqd")
    run_random_start(alg, robot_transitions)
    assert alg.training_due()
    report = alg.train(robot_transitions, robot_transitions.states[0])
    assert report.holdout_nll < report.holdout_nll_before
    assert not alg.training_due()
    real_elites = len(alg.archive)
    assert alg.imagine(3) == real_elites + 2 * 64  # the real elites, then two batches
    plan = alg.ask(context(CENTRE, robot_transitions.states[0]))
    assert plan.mode is Mode.EXPLORE
    assert plan.reason == "bsp"
    assert plan.exploration > 0.0  # predicted to end safely
    assert plan.candidate_id is not None
    assert plan.predicted_descriptor is not None
    assert np.linalg.norm(plan.predicted_descriptor) < 0.2  # within the buffer from the centre
    told = alg.tell(
        plan, Outcome(fitness=-0.3, descriptor=np.array([0.05, 0.02]), heading_change_rad=0.1)
    )
    assert told.verdict.kept
    assert plan.candidate_id not in alg.imagination.candidates().ids.tolist()


def test_the_bsp_re_predicts_its_shortlist_from_the_current_state(robot_transitions) -> None:
    alg = algorithm("rfqd")
    run_random_start(alg, robot_transitions)
    alg.train(robot_transitions, robot_transitions.states[0])
    alg.imagine(2)
    now = robot_transitions.states[123]  # not the reference state of the imagination
    plan = alg.ask(context(CENTRE, now))
    assert plan.reason == "bsp"
    fresh = alg.model.rollout(now, plan.genotype[None])
    np.testing.assert_allclose(plan.predicted_descriptor, fresh.descriptors[0], atol=1e-6)
    assert plan.disagreement == pytest.approx(float(fresh.disagreement[0]), abs=1e-6)


def test_retraining_comes_every_ten_evaluations(robot_transitions) -> None:
    alg = algorithm("rfqd")
    run_random_start(alg, robot_transitions)
    alg.train(robot_transitions, robot_transitions.states[0])
    alg.imagine(1)
    for _ in range(9):
        alg.tell(
            alg.ask(context(CENTRE)),
            Outcome(fitness=-1.0, descriptor=np.array([0.01, 0.0]), heading_change_rad=0.0),
        )
        assert not alg.training_due()
    alg.tell(
        alg.ask(context(CENTRE)),
        Outcome(fitness=-1.0, descriptor=np.array([0.01, 0.0]), heading_change_rad=0.0),
    )
    assert alg.training_due()


def test_random_recovery_explores_at_random_and_is_walked_back(robot_transitions) -> None:
    alg = algorithm("random-recovery")
    run_random_start(alg, robot_transitions)
    plan = alg.ask(context(CENTRE))
    assert (plan.mode, plan.reason) == (Mode.EXPLORE, "random")
    assert not alg.training_due()  # no model: nothing to train
    assert alg.ask(context(Pose2D(0.55, 0.0, np.pi))).mode is Mode.RECOVER


@pytest.mark.parametrize("variant", ["rfqd", "no-da", "random-recovery"])
def test_recovery_variants_recover_and_update_the_controller(variant, robot_transitions) -> None:
    alg = algorithm(variant)
    run_random_start(alg, robot_transitions)
    outside = Pose2D(0.55, 0.0, np.pi)  # beyond the zone, facing the centre
    plan = alg.ask(context(outside))
    assert (plan.mode, plan.reason) == (Mode.RECOVER, "recovery")
    index = alg.archive.index_of(plan.archive_id)
    before_f = float(alg.archive.fitnesses[index])
    before_d = alg.archive.descriptors[index].copy()
    measured = np.array([0.3, 0.0])
    told = alg.tell(plan, Outcome(fitness=-0.2, descriptor=measured, heading_change_rad=0.4))
    assert told.mode is Mode.RECOVER
    assert told.verdict.kept  # the recovery controller's entry is updated in place
    i = alg.archive.index_of(plan.archive_id)
    assert alg.archive.fitnesses[i] == pytest.approx(0.2 * before_f + 0.8 * -0.2)
    np.testing.assert_allclose(alg.archive.descriptors[i], 0.2 * before_d + 0.8 * measured)
    assert alg.mode_counts[Mode.RECOVER] == 1
    # Still recovering until past the buffer, then exploring again.
    assert alg.ask(context(Pose2D(0.3, 0.0, np.pi))).mode is Mode.RECOVER
    assert alg.ask(context(Pose2D(0.1, 0.0, np.pi))).mode is Mode.EXPLORE


def _forward_walkers(alg: RFQD, *, step_m: tuple[float, float] = (0.05, 0.3)) -> None:
    rng = np.random.default_rng(0)
    for _ in range(10):  # elites that all walk forward, none turning
        plan = alg.ask(context(CENTRE))
        alg.tell(
            plan,
            Outcome(
                fitness=-1.0,
                descriptor=np.array([rng.uniform(*step_m), 0.0]),
                heading_change_rad=0.0,
            ),
        )


def test_recovery_tries_a_new_controller_when_the_archive_cannot_home(robot_transitions) -> None:
    alg = RFQD(parse_config("", [*SMALL, "run.variant=no-da", "recovery.symmetric_images=false"]))
    _forward_walkers(alg)
    plan = alg.ask(context(Pose2D(0.6, 0.0, 0.0)))  # facing away from the centre
    assert (plan.mode, plan.reason) == (Mode.RECOVER, "recovery: new controller")
    assert plan.archive_id is None
    size = len(alg.archive)
    alg.tell(plan, Outcome(fitness=-0.5, descriptor=np.array([-0.4, 0.1]), heading_change_rad=0.0))
    assert len(alg.archive) == size + 1  # judged as a new controller: now recovery can home
    assert alg.ask(context(Pose2D(0.6, 0.0, 0.0))).reason == "recovery"


def test_without_a_model_recovery_runs_the_image_of_an_elite_that_homes() -> None:
    alg = algorithm("no-da")
    assert alg.config.recovery.symmetric_images
    _forward_walkers(alg)
    farthest = int(np.argmax(alg.archive.descriptors[:, 0]))
    pose = Pose2D(0.6, 0.0, 0.0)  # facing away: no elite homes, walking backwards does
    assert not alg.recovery.choose(pose, alg.archive).makes_progress
    plan = alg.ask(context(pose))
    assert (plan.mode, plan.reason, plan.archive_id) == (Mode.RECOVER, "recovery: image", None)
    # The half turn (or its mirror: the same walk straight back) of the longest walker.
    half_turns = [
        image_genotypes(alg.archive.genotypes[farthest], image, samples=100)[0]
        for image in GAIT_IMAGES
        if image.quarter_turns == 2
    ]
    assert any(np.array_equal(plan.genotype, g) for g in half_turns)
    assert plan.predicted_descriptor is not None
    np.testing.assert_allclose(
        plan.predicted_descriptor, [-alg.archive.descriptors[farthest, 0], 0.0], atol=1e-12
    )
    size = len(alg.archive)
    alg.tell(
        plan, Outcome(fitness=-0.5, descriptor=np.array([-0.28, 0.01]), heading_change_rad=0.0)
    )
    assert len(alg.archive) == size + 1  # measured: judged as a new controller
    assert alg.ask(context(pose)).reason == "recovery"  # and now an elite homes
    # Elites that do not move have no image that does: a new controller, as before.
    still = algorithm("no-da")
    _forward_walkers(still, step_m=(0.0, 0.0))
    assert still.ask(context(pose)).reason == "recovery: new controller"


def test_with_a_model_recovery_passes_over_the_elites_it_predicts_would_tip(
    robot_transitions,
) -> None:
    alg = algorithm("rfqd")
    run_random_start(alg, robot_transitions)
    assert isinstance(alg.plan(context(Pose2D(0.6, 0.0, 0.0))), Plan)  # no model: nothing to ask
    alg.train(robot_transitions, robot_transitions.states[0])
    ctx = context(Pose2D(0.6, 0.0, 0.0), robot_transitions.states[0])
    request = alg.plan(ctx)
    assert isinstance(request, TipCheckRequest)
    positions = alg.recovery.first_steps(ctx.pose, alg.archive)
    np.testing.assert_array_equal(request.archive_ids, alg.archive.ids[positions])
    np.testing.assert_array_equal(request.genotypes, alg.archive.genotypes[positions])
    # The model's answer is the BSP's test: a predicted tilt past the margin.
    learner = alg.local_learner()
    rollout = learner.model.rollout(ctx.state, request.genotypes)
    np.testing.assert_array_equal(
        learner.predicted_tipping(ctx.state, request.genotypes),
        np.asarray(rollout.max_tilt_rad) > 1.0 - alg.config.imagination.tip_margin_rad,
    )
    plain = alg.complete_tip_check(ctx, request, None)  # no answer: as without a model
    assert isinstance(plain, Plan)
    assert plain.reason == "recovery"
    told_tips = request.archive_ids == plain.archive_id
    avoiding = alg.complete_tip_check(ctx, request, told_tips)
    assert isinstance(avoiding, Plan)
    assert avoiding.mode is Mode.RECOVER
    assert avoiding.archive_id not in (None, plain.archive_id)
    assert avoiding.reason == "recovery (passed over 1 predicted to tip)"
    everything = alg.complete_tip_check(ctx, request, np.ones(len(request.archive_ids), bool))
    assert everything == SelectionRequest("home")  # a new controller, imagined
    # An elite not asked about is not run unasked when those asked about all tip.
    two = TipCheckRequest("recovery", request.archive_ids[:2], request.genotypes[:2])
    assert alg.complete_tip_check(ctx, two, np.ones(2, bool)) == SelectionRequest("home")
    assert (
        alg.complete_tip_check(ctx, two, np.array([True, False])).archive_id
        == (request.archive_ids[1])
    )
    with pytest.raises(ValueError, match="tip check: 2 answers for"):
        alg.complete_tip_check(ctx, request, np.zeros(2, bool))
    # ask() goes the same way: with a margin that makes every tilt a tip, no elite is run.
    strict = RFQD(parse_config("", [*SMALL, "imagination.tip_margin_rad=1.0"]))
    run_random_start(strict, robot_transitions)
    strict.train(robot_transitions, robot_transitions.states[0])
    assert strict.ask(ctx).reason == "recovery: new controller"
    off = RFQD(parse_config("", [*SMALL, "recovery.avoid_tipping=false"]))
    run_random_start(off, robot_transitions)
    off.train(robot_transitions, robot_transitions.states[0])
    assert off.plan(ctx).reason == "recovery"  # type: ignore[union-attr]


def test_outside_the_ring_recovery_variants_stop(robot_transitions) -> None:
    alg = algorithm("rfqd")
    run_random_start(alg, robot_transitions)
    plan = alg.ask(context(Pose2D(0.8, 0.0, 0.0)))
    assert plan.mode is Mode.STOP
    with pytest.raises(ValueError, match="STOP"):
        alg.tell(plan, Outcome(fitness=-1.0, descriptor=np.zeros(2), heading_change_rad=0.0))


def test_no_recovery_keeps_exploring_with_the_least_unsafe_candidate(robot_transitions) -> None:
    alg = algorithm("no-recovery")
    run_random_start(alg, robot_transitions)
    alg.train(robot_transitions, robot_transitions.states[0])
    alg.imagine(2)
    plan = alg.ask(context(Pose2D(0.6, 0.0, 0.0)))  # in the ring, where nothing is safe
    assert plan.mode is Mode.EXPLORE
    assert plan.reason == "no safe candidate: least unsafe"


def test_random_variant_is_random_forever(robot_transitions) -> None:
    alg = algorithm("random")
    run_random_start(alg, robot_transitions)
    assert alg.ask(context(CENTRE)).reason == "random"
    assert not alg.training_due()


def test_a_discarded_controller_bans_its_relatives_and_the_ban_is_resumed(
    robot_transitions,
) -> None:
    # A fine archive: the small model predicts a compressed spread (about 5 cm). Its few
    # candidates are far apart in genotype space, hence the wide radius.
    alg = RFQD(
        parse_config(
            "", [*SMALL, "run.variant=rfqd", "archive.l_m=0.01", "imagination.tip_ban_radius=1.4"]
        )
    )
    run_random_start(alg, robot_transitions)
    alg.train(robot_transitions, robot_transitions.states[0])
    alg.imagine(6)
    plan = alg.ask(context(CENTRE, robot_transitions.states[0]))
    assert plan.reason == "bsp"
    before = np.linalg.norm(alg.imagination.candidates().genotypes - plan.genotype, axis=1)
    assert np.sum((before > 0) & (before < 1.4)) >= 1  # a relative, besides the pick itself
    alg.discard(plan)  # the watchdog stopped it for tipping the robot
    after = np.linalg.norm(alg.imagination.candidates().genotypes - plan.genotype, axis=1)
    assert np.all(after >= 1.4)
    assert len(after) == np.sum(before >= 1.4) > 0  # the others are still offered
    # A resumed run (a fresh in-process learner from the checkpoint's state) keeps the ban.
    state = alg.state()
    state["imagination"] = None  # a learner that starts afresh learns it from "tipped"
    resumed = RFQD.from_state(alg.config, state, None)
    np.testing.assert_array_equal(np.array(resumed.tipped), [plan.genotype])
    resumed.snapshot = None
    np.testing.assert_array_equal(
        resumed.local_learner().imagination.tipped_genotypes, [plan.genotype]
    )


def test_the_bsp_picks_state_their_calibrated_expected_error(robot_transitions) -> None:
    alg = RFQD(parse_config("", [*SMALL, "imagination.calibration_min_picks=2"]))
    run_random_start(alg, robot_transitions)
    assert alg.calibration.picks == 0  # random controllers are no model picks
    alg.train(robot_transitions, robot_transitions.states[0])
    alg.imagine(4)
    ratios = []
    for i in range(4):
        alg.imagine(2)
        plan = alg.ask(context(CENTRE, robot_transitions.states[i]))
        assert plan.reason == "bsp"
        assert plan.disagreement is not None
        # The factor stated with a pick is the one fitted on the picks before it.
        expected = 1.0 if len(ratios) < 2 else float(np.median(ratios))
        assert plan.disagreement_scale == pytest.approx(expected)
        missed = plan.predicted_descriptor + np.array([3.0 * plan.disagreement, 0.0])
        ratios.append(3.0)  # landed three disagreements from its prediction
        alg.tell(plan, Outcome(fitness=-0.5, descriptor=missed, heading_change_rad=0.0))
    assert alg.calibration.scale == pytest.approx(3.0)
    # An archive controller walked home states no disagreement: it does not count.
    recovery = alg.ask(context(Pose2D(0.55, 0.0, np.pi), robot_transitions.states[0]))
    assert recovery.archive_id is not None  # an elite, maybe passing over predicted tippers
    assert recovery.reason.startswith("recovery")
    assert recovery.disagreement is None
    far = Outcome(fitness=-0.5, descriptor=np.array([5.0, 0.0]), heading_change_rad=0.0)
    alg.tell(recovery, far)
    assert alg.calibration.picks == 4
    snapshot = alg.learning_snapshot()
    resumed = RFQD.from_state(alg.config, alg.state(), snapshot.weights)
    assert resumed.calibration.scale == pytest.approx(3.0)
    assert resumed.calibration.picks == 4


def test_without_calibration_picks_state_no_factor(robot_transitions) -> None:
    alg = RFQD(parse_config("", [*SMALL, "imagination.calibration_window=0"]))
    run_random_start(alg, robot_transitions)
    alg.train(robot_transitions, robot_transitions.states[0])
    alg.imagine(4)
    plan = alg.ask(context(CENTRE, robot_transitions.states[0]))
    assert plan.reason == "bsp"
    assert plan.disagreement_scale is None
