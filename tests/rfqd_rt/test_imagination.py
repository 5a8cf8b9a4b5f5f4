"""rfqd_rt.imagination: bounded slices, re-sync on a new model, executed controllers."""

from __future__ import annotations

import numpy as np
import pytest

from rfqd_rt import imagination as imagination_module
from rfqd_rt.config import parse_config
from rfqd_rt.imagination import ImaginedQD, RiskMemo, near_any, tip_risk, too_risky
from rfqd_rt.model import ProbabilisticEnsemble
from rfqd_rt.qd import IMAGINED_EXTRAS, make_archive

# A fine archive: the small test model predicts a compressed spread (about 5 cm).
CONFIG = parse_config("", ["model.hidden_units=64", "model.max_epochs=20", "archive.l_m=0.01"])


@pytest.fixture(scope="module")
def model(robot_transitions) -> ProbabilisticEnsemble:
    m = ProbabilisticEnsemble(CONFIG.model, CONFIG.controller, control_hz=50.0)
    m.train(robot_transitions, np.random.default_rng(0))
    return m


def real_archive(n: int = 12, seed: int = 0):
    rng = np.random.default_rng(seed)
    a = make_archive(CONFIG)
    while len(a) < n:
        a.add(rng.random(24), -rng.random() * 3, rng.uniform(-0.3, 0.3, 2), [rng.uniform(-1, 1)])
    return a


def imagination(model, batch_size: int = 8) -> ImaginedQD:
    return ImaginedQD(
        archive=make_archive(CONFIG, IMAGINED_EXTRAS),
        model=model,
        rng=np.random.default_rng(1),
        batch_size=batch_size,
    )


def stepped_imagination(model, robot_transitions) -> ImaginedQD:  # type: ignore[no-untyped-def]
    """Resynced on 12 real elites and 4 slices of 64 imagined: candidates to withhold."""
    imagined = imagination(model, batch_size=64)
    imagined.resync(real_archive(12), robot_transitions.states[0])
    for _ in range(4):
        imagined.step()
    return imagined


def test_needs_a_trained_model_and_a_resync(model, robot_transitions) -> None:
    untrained = ProbabilisticEnsemble(CONFIG.model, CONFIG.controller, control_hz=50.0)
    with pytest.raises(RuntimeError, match="trained model"):
        imagination(untrained).step()
    with pytest.raises(RuntimeError, match="resync"):
        imagination(model).step()


def test_resync_predicts_the_real_elites_first_in_bounded_slices(model, robot_transitions) -> None:
    imagined = imagination(model, batch_size=5)
    real = real_archive(12)
    imagined.resync(real, robot_transitions.states[0])
    assert imagined.pending == 12
    imagined.step()
    assert (imagined.pending, imagined.imagined_evaluations) == (7, 5)
    imagined.step()
    imagined.step()
    assert (imagined.pending, imagined.imagined_evaluations) == (0, 12)
    # What it holds is the model's prediction for those genotypes, not the real measurement.
    rollout = model.rollout(robot_transitions.states[0], imagined.archive.genotypes)
    np.testing.assert_allclose(imagined.archive.descriptors, rollout.descriptors, atol=1e-6)
    np.testing.assert_allclose(imagined.archive.extras[:, 0], rollout.heading_change, atol=1e-6)
    np.testing.assert_allclose(imagined.archive.extras[:, 1], rollout.disagreement, atol=1e-6)


def test_offspring_grow_the_imagined_archive(model, robot_transitions) -> None:
    imagined = imagination(model, batch_size=64)
    imagined.resync(real_archive(12), robot_transitions.states[0])
    imagined.step()  # the 12 real elites
    before = len(imagined.archive)
    for _ in range(5):
        imagined.step()
    assert imagined.imagined_evaluations == 12 + 5 * 64
    assert len(imagined.archive) > before
    c = imagined.candidates()
    assert len(c) == len(imagined.archive)
    assert np.all(c.disagreement >= 0)


def test_executed_controllers_are_not_offered_again(model, robot_transitions) -> None:
    imagined = imagination(model, batch_size=64)
    imagined.resync(real_archive(12), robot_transitions.states[0])
    imagined.step()
    first = imagined.candidates()
    imagined.mark_executed(first.genotypes[0], int(first.ids[0]))
    assert int(first.ids[0]) not in imagined.candidates().ids.tolist()
    # A new model: everything is re-predicted, and the executed genotype stays withheld.
    imagined.resync(real_archive(12), robot_transitions.states[0])
    imagined.step()
    offered = imagined.candidates().genotypes
    assert not np.any(np.all(offered == first.genotypes[0], axis=1))
    assert np.any(
        np.all(imagined.archive.genotypes == first.genotypes[0], axis=1)
    )  # still a parent


def test_offspring_predicted_to_tip_the_robot_never_become_candidates(
    model, robot_transitions
) -> None:
    start = robot_transitions.states[0]
    genotypes = np.random.default_rng(7).random((64, 24))
    tilts = model.rollout(start, genotypes).max_tilt_rad
    limit = float(np.median(tilts))  # half of them predicted past it
    guarded = imagination(model, batch_size=64)
    guarded.max_tilt_rad = limit
    guarded.reference_state = start
    guarded.model_version = 0
    rollout = model.rollout(start, genotypes)
    guarded.insert(genotypes, rollout)
    assert guarded.rejected_for_tipping == int((tilts > limit).sum()) > 0
    kept = guarded.archive.genotypes
    kept_tilts = model.rollout(start, kept).max_tilt_rad
    assert len(kept) > 0
    assert np.all(kept_tilts <= limit + 1e-6)
    unguarded = imagination(model, batch_size=64)  # no limit: the same batch keeps more
    unguarded.insert(genotypes, rollout)
    assert unguarded.rejected_for_tipping == 0
    assert len(unguarded.archive) > len(kept)


def test_near_any_is_a_euclidean_ball_and_off_at_radius_zero() -> None:
    banned = np.zeros((1, 24))
    genotypes = np.zeros((3, 24))
    genotypes[1, 0] = 0.19  # inside 0.2
    genotypes[2, :2] = 0.15  # 0.212 away: outside, though each gene is within 0.2
    np.testing.assert_array_equal(near_any(genotypes, banned, 0.2), [True, True, False])
    assert not near_any(genotypes, banned, 0.0).any()
    assert not near_any(genotypes, np.empty((0, 24)), 0.2).any()


def test_relatives_of_a_tipping_controller_are_offered_no_more(model, robot_transitions) -> None:
    imagined = stepped_imagination(model, robot_transitions)
    before = imagined.candidates()
    tipper = before.genotypes[0]
    # A radius that takes in its three nearest relatives (the first is itself).
    radius = float(np.sort(np.linalg.norm(before.genotypes - tipper, axis=1))[3]) + 1e-6
    imagined.tip_ban_radius = radius
    near = near_any(before.genotypes, tipper[None], radius)
    assert near.sum() == 4 < len(before)  # relatives to ban, and others to keep
    imagined.mark_tipped(tipper, int(before.ids[0]))
    after = imagined.candidates()
    assert not near_any(after.genotypes, tipper[None], radius).any()
    assert set(before.ids[~near].tolist()) <= set(after.ids.tolist())  # the rest stay offered
    # Nor are relatives kept when imagined afresh: a batch of them is rejected.
    relatives = np.clip(tipper + np.random.default_rng(3).normal(0, radius / 10, (16, 24)), 0, 1)
    kept = imagined.insert(relatives, model.rollout(robot_transitions.states[0], relatives))
    assert kept == 0
    assert imagined.rejected_near_tipped >= 16
    # The ban survives a checkpoint, and a checkpoint from before it loads with none.
    state = imagined.state()
    restored = imagination(model, batch_size=64)
    restored.tip_ban_radius = radius
    restored.load_state(state)
    np.testing.assert_array_equal(restored.tipped_genotypes, tipper[None])
    assert len(restored.candidates()) == len(after)
    del state["tipped_genotypes"]
    restored.load_state(state)
    assert len(restored.tipped_genotypes) == 0


def test_tip_risk_is_the_share_of_tippers_among_the_nearest_distinct_executed() -> None:
    rng = np.random.default_rng(5)
    executed = rng.random((30, 24))
    tipped = executed[::3]  # 10 of the 30
    genotypes = rng.random((7, 24))
    # A repeat counts once: recovery runs the same elites again and again.
    repeated = np.concatenate([executed, executed[:5], tipped[:2]])
    share = tip_risk(genotypes, repeated, tipped, 6)
    is_tipper = np.array([any(np.array_equal(e, t) for t in tipped) for e in executed])
    for g, got in zip(genotypes, share, strict=True):
        nearest = np.argsort(np.linalg.norm(executed - g, axis=1))[:6]
        assert got == pytest.approx(is_tipper[nearest].mean())
    assert not tip_risk(genotypes, executed[:5], tipped[:2], 6).any()  # fewer than 6 run
    with pytest.raises(ValueError, match="neighbours = 0: must be >= 1"):
        tip_risk(genotypes, executed, tipped, 0)


def test_candidates_among_tippers_are_withheld_with_tip_risk_share(
    model, robot_transitions
) -> None:
    imagined = stepped_imagination(model, robot_transitions)
    before = imagined.candidates()
    # The robot ran 8 controllers: 2 close to the first candidate, which tipped, and 6
    # others (uniform genes).
    first = before.genotypes[0]
    far = [np.full(24, v) for v in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)]
    ran = [np.clip(first + 0.01 * (i + 1), 0, 1) for i in range(2)] + far
    for genotype in ran[2:]:
        imagined.mark_executed(genotype)
    for genotype in ran[:2]:
        imagined.mark_tipped(genotype)
    assert len(imagined.candidates()) == len(before)  # tip_risk_share 0: off
    imagined.tip_risk_share, imagined.tip_risk_neighbours = 0.5, 4
    share = tip_risk(before.genotypes, np.array(ran), np.array(ran[:2]), 4)
    after = imagined.candidates()
    assert 0 < (share >= 0.5).sum() < len(before)  # some withheld, some kept
    assert set(after.ids.tolist()) == set(before.ids[share < 0.5].tolist())
    with pytest.raises(ValueError, match=r"tip_risk_share = 1.5: must be in \[0, 1\]"):
        ImaginedQD(archive=make_archive(CONFIG, IMAGINED_EXTRAS), model=model,
                   rng=np.random.default_rng(1), tip_risk_share=1.5)  # fmt: skip


def test_the_risk_memo_judges_each_genotype_once_until_told_to_forget() -> None:
    rule = (0.5, 4)  # (share, neighbours): what the answers are of
    asked: list[int] = []

    def judge(batch: np.ndarray) -> np.ndarray:
        asked.append(len(batch))
        return batch[:, 0] > 0.5

    memo = RiskMemo()
    rows = np.random.default_rng(0).random((20, 24))
    np.testing.assert_array_equal(memo.risky(rows, judge, rule), rows[:, 0] > 0.5)
    np.testing.assert_array_equal(memo.risky(rows[5:], judge, rule), rows[5:, 0] > 0.5)
    assert asked == [20]  # the second question was answered from memory
    more = np.concatenate([rows[:3], np.random.default_rng(1).random((4, 24))])
    np.testing.assert_array_equal(memo.risky(more, judge, rule), more[:, 0] > 0.5)
    assert asked == [20, 4]  # only the new ones
    memo.forget()
    memo.risky(rows[:2], judge, rule)
    assert asked == [20, 4, 2]
    # Asked about ever new genotypes (imagining long without an execution), it keeps a
    # bounded number: the last question's, once it outgrows them.
    for seed in range(2, 40):
        memo.risky(np.random.default_rng(seed).random((100, 24)), judge, rule)
    assert len(memo) <= 4 * 100 + 1024


def test_tip_risk_is_judged_once_per_execution_and_answers_as_if_judged_afresh(
    model, robot_transitions, monkeypatch
) -> None:
    judged: list[int] = []

    def counting(genotypes, *args):  # type: ignore[no-untyped-def]
        judged.append(len(genotypes))
        return too_risky(genotypes, *args)

    monkeypatch.setattr(imagination_module, "too_risky", counting)
    imagined = stepped_imagination(model, robot_transitions)
    imagined.tip_risk_share, imagined.tip_risk_neighbours = 0.5, 4
    first, first_id = imagined.candidates().genotypes[0], int(imagined.candidates().ids[0])
    far = [np.full(24, v) for v in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)]
    for genotype in far:
        imagined.mark_executed(genotype)

    def afresh(share: float = 0.5) -> set[int]:
        """The candidates' ids as the rule decides them with nothing remembered."""
        a = imagined.archive
        executed = imagined.executed_genotypes
        offer = np.array([int(i) not in imagined._executed for i in a.ids], dtype=bool)
        offer &= ~too_risky(a.genotypes, executed, imagined.tipped_genotypes, share, 4)
        return set(a.ids[offer].tolist())

    for step in range(3):
        if step == 1:
            imagined.mark_tipped(np.clip(first + 0.01, 0, 1))
            imagined.mark_tipped(np.clip(first + 0.02, 0, 1))
        judged.clear()
        offered = set(imagined.candidates().ids.tolist())
        assert offered == afresh()
        assert sum(judged) > 0  # an execution since: judged again
        if step == 1:  # beside two tippers of its 4 nearest: withheld
            assert first_id not in offered
        judged.clear()
        assert set(imagined.candidates().ids.tolist()) == offered
        assert judged == []  # asked again at once: nothing judged
        imagined.step()  # a slice lands: only its new entries are judged
        imagined.candidates()
        assert sum(judged) <= imagined.batch_size
        imagined.mark_executed(np.full(24, 0.1 * step + 0.05))
    # The rule's keys changed (share 0.5 to 0.75): answered afresh under the new ones.
    imagined.tip_risk_share = 0.75
    judged.clear()
    assert set(imagined.candidates().ids.tolist()) == afresh(0.75)
    assert sum(judged) > 0


def test_without_a_ban_radius_only_the_tipping_controller_is_withheld(
    model, robot_transitions
) -> None:
    imagined = stepped_imagination(model, robot_transitions)  # tip_ban_radius 0
    before = imagined.candidates()
    imagined.mark_tipped(before.genotypes[0], int(before.ids[0]))
    assert len(imagined.candidates()) == len(before) - 1
