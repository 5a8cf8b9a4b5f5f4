"""Walls and damage in the simulation, and ``rfqd-rt navigate`` end to end (short)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from drivers.sim_qutee import QuteeSimulation
from replay.mcap_file import read_recording
from replay.run_directory import RunDirectory
from rfqd_rt import messages as msg
from rfqd_rt.config import ConfigError, parse_config
from rfqd_rt.maze import Box
from rfqd_rt.pose import Pose2D
from scheduler.cli import main
from scheduler.navigation.trials import leg_joints
from tests.helpers import small_recorded_run

SIM = parse_config("", []).sim


def test_a_wall_is_solid_and_touching_it_is_detected() -> None:
    wall = Box(0.2, -0.3, 0.24, 0.3)
    with QuteeSimulation(SIM, walls=[wall]) as world:
        world.step(100)
        assert not world.touching_walls()
        for _ in range(600):  # shove the robot at the wall for 2.4 s
            world.apply_body_push((3.0, 0.0, 0.0))
            world.step(1)
            touched = world.touching_walls()
            if touched:
                break
        assert touched
        normals = np.array(world.wall_contact_normals())
        # Pushed along +x into a wall whose face is at x_min: into the wall is +x.
        assert len(normals) >= 1
        np.testing.assert_allclose(normals.mean(axis=0), [1.0, 0.0], atol=0.1)
        world.step(250)
        assert world.base_pose().position_m[0] < wall.x_min  # it did not go through
    with QuteeSimulation(SIM, walls=[wall]) as world:
        world.step(100)
        assert world.wall_contact_normals() == []


def test_a_damaged_leg_has_no_force() -> None:
    with QuteeSimulation(SIM, start=Pose2D(0.0, 0.0, 0.0)) as world:
        world.disable_joints(leg_joints(1))
        targets = np.zeros(12)
        targets[[0, 3]] = 0.8  # leg 1's shoulder (damaged) and leg 2's (working)
        world.set_joint_targets(targets)
        world.step(250)
        q = world.joint_state().positions_rad
        assert q[3] == pytest.approx(0.8, abs=0.05)
        assert abs(q[0] - 0.8) > 0.3  # limp: it goes where the body drags it
    with pytest.raises(ValueError, match="leg 5: must be 1-4"):
        leg_joints(5)


def test_a_locked_leg_holds_its_stand_angles_whatever_it_is_commanded() -> None:
    targets = np.zeros(12)
    targets[[0, 3]] = 0.8  # leg 1's shoulder (to be locked) and leg 2's (working)
    with QuteeSimulation(SIM, start=Pose2D(0.0, 0.0, 0.0)) as world:
        world.set_joint_targets(targets)
        world.step(250)
        assert world.joint_state().positions_rad[0] == pytest.approx(0.8, abs=0.05)
        world.lock_joints(leg_joints(1))  # takes hold at once, not at the next command
        world.step(250)
        q = world.joint_state().positions_rad
        np.testing.assert_allclose(q[:3], 0.0, atol=0.05)
        world.set_joint_targets(-targets)
        world.set_torque(False)
        world.set_torque(True)
        world.set_joint_targets(targets)
        world.step(250)
        q = world.joint_state().positions_rad
        np.testing.assert_allclose(q[:3], 0.0, atol=0.05)  # held, with force: not dragged
        assert q[3] == pytest.approx(0.8, abs=0.05)
        with pytest.raises(ValueError, match="joint 12: must be 0-11"):
            world.lock_joints([12])


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    return small_recorded_run(tmp_path_factory.mktemp("nav") / "run", 8)


def test_navigate_runs_trials_and_records_them(small_run: Path, capsys) -> None:
    code = main(["navigate", str(small_run), "--trials", "2", "--damage", "3",
                 "--set", "navigation.max_actions=3"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    assert "learning on, leg 3 damaged" in out
    assert out.count("trial ") >= 2
    (folder,) = (small_run / "navigation").iterdir()
    rows = list(csv.DictReader((folder / "results.csv").open()))
    assert [r["trial"] for r in rows] == ["0", "1"]
    assert all(int(r["actions"]) <= 3 for r in rows)
    assert (folder / "paths.png").stat().st_size > 10_000
    episodes = [m for m in read_recording(folder / "trial-0" / "run.mcap").messages
                if m.key.endswith("/episode")]  # fmt: skip
    assert len(episodes) == int(rows[0]["actions"])
    # In the simulated world, leg 3 is limp: dragged by the body, far from its targets.
    measured, targets = recorded_joints(folder / "trial-0" / "run.mcap")
    error = np.abs(measured - targets).mean(axis=0).reshape(4, 3).mean(axis=1)
    assert error[2] > 3 * np.delete(error, 2).max(), error


def recorded_joints(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(measured, commanded)`` joint angles of a recorded trial, ``(ticks, 12)`` each."""
    messages = read_recording(path).messages
    measured = [msg.JointsMessage.model_validate_json(m.data).positions_rad
                for m in messages if m.key.endswith("/joints")]  # fmt: skip
    commanded = [msg.CommandMessage.model_validate_json(m.data).targets_rad
                 for m in messages if m.key.endswith("/command")]  # fmt: skip
    assert len(measured) == len(commanded) >= 50  # an action or more at 50 Hz
    return np.array(measured), np.array(commanded)


def test_navigate_refuses_an_unreachable_goal_and_bad_input(
    small_run: Path, tmp_path: Path, capsys
) -> None:
    walled = tmp_path / "walled.toml"
    walled.write_text(
        'name = "walled"\n[arena]\nx_min = -0.5\nx_max = 1.5\ny_min = -0.5\ny_max = 0.5\n'
        "[start]\nx = 0.0\ny = 0.0\n[goal]\nx = 1.0\ny = 0.0\n"
        "[[walls]]\nbox = [0.45, -0.5, 0.55, 0.5]\n"
    )
    assert main(["navigate", str(small_run), "--maze", str(walled), "--trials", "1"]) == 2
    assert "cannot be reached" in capsys.readouterr().err
    assert main(["navigate", str(small_run), "--trials", "0"]) == 2
    assert "--trials 0: must be at least 1" in capsys.readouterr().err
    assert main(["navigate", str(small_run), "--controllers", "999"]) == 2
    assert "the repertoire has" in capsys.readouterr().err
    folders = set((small_run / "navigation").glob("*"))
    assert main(["navigate", str(small_run), "--damage", "1", "--damage-kind", "stuck"]) == 2
    assert "damage kind 'stuck': must be one of limp, locked" in capsys.readouterr().err
    assert set((small_run / "navigation").glob("*")) == folders  # refused before anything ran
    assert main(["navigate", str(small_run), "--damage-kind", "locked"]) == 2
    assert "--damage-kind locked: needs --damage LEG (1-4)" in capsys.readouterr().err


def test_navigate_with_a_locked_leg_says_so(tmp_path: Path, small_run: Path, capsys) -> None:
    code = main(["navigate", str(small_run), "--trials", "1", "--damage", "2",
                 "--damage-kind", "locked", "--set", "navigation.max_actions=1"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    assert "leg 2 damaged (locked)" in out
    (folder,) = [p for p in (small_run / "navigation").iterdir() if p.name.endswith("-leg2-locked")]
    # In the simulated world, leg 2 holds still whatever it is commanded; the others follow.
    measured, targets = recorded_joints(folder / "trial-0" / "run.mcap")
    assert np.ptp(measured[:, 3:6], axis=0).max() < 0.1
    assert np.ptp(targets[:, 3:6], axis=0).max() > 0.2
    error = np.abs(measured - targets).mean(axis=0).reshape(4, 3).mean(axis=1)
    assert error[1] > 3 * np.delete(error, 1).max(), error


def box_maze(half_width_m: float):  # type: ignore[no-untyped-def]
    """An empty square arena around the start, the goal 0.1 m off on each axis."""
    from rfqd_rt.maze import parse_maze

    w = half_width_m
    return parse_maze(
        f'name = "box"\n[arena]\nx_min = {-w}\nx_max = {w}\ny_min = {-w}\ny_max = {w}\n'
        "[start]\nx = 0.0\ny = 0.0\n[goal]\nx = 0.1\ny = 0.1\n"
    )


def box_trial_overrides(max_actions: int) -> list[str]:
    """Navigation keys for a box: nothing refused for being near a wall, fast."""
    return [
        f"navigation.max_actions={max_actions}", "navigation.collision_radius_m=0",
        "navigation.robot_radius_m=0", "navigation.goal_tolerance_m=0.01", "run.speed=inf",
    ]  # fmt: skip


def test_a_trial_can_end_at_its_first_collision(small_run: Path) -> None:
    from scheduler.navigation.trials import load_repertoire, run_trial

    # A box of an arena barely wider than the robot's legs: moving at all touches a wall.
    box = box_maze(0.2)
    repertoire, _ = load_repertoire(small_run)
    common = box_trial_overrides(10)
    going_on = run_trial(parse_config("", common), box, repertoire, trial=0)
    assert going_on.collisions > 1
    assert going_on.stop_reason == "10 actions"
    stopping = parse_config("", [*common, "navigation.stop_on_collision=true"])
    result = run_trial(stopping, box, repertoire, trial=0)
    assert result.stop_reason == "collision"
    assert result.collisions == 1
    assert not result.success


def test_an_action_that_touched_a_wall_is_learned_only_if_asked(small_run: Path, tmp_path) -> None:
    from scheduler.navigation.trials import load_repertoire, run_trial

    # A box so tight that every action touches a wall.
    box = box_maze(0.17)
    repertoire, _ = load_repertoire(small_run)
    common = box_trial_overrides(4)

    def predictions_off_the_record(learn: bool) -> list[float]:
        """Per action, how far the GP's prediction was from the controller's record (m)."""
        record = RunDirectory.at(tmp_path / f"learn-{learn}")
        learning = f"navigation.collision_learning={'censored' if learn else 'ignored'}"
        config = parse_config("", [*common, learning])
        result = run_trial(config, box, repertoire, trial=0, record_in=record)
        assert result.collisions == result.actions == 4
        gaps = []
        for m in read_recording(record.path / "run.mcap").messages:
            if m.key.endswith("/episode"):
                episode = json.loads(m.data)
                i = int(
                    np.flatnonzero((repertoire.genotypes == episode["genotype"]).all(axis=1))[0]
                )
                gaps.append(float(np.hypot(*(np.subtract(
                    episode["predicted_descriptor_m"], repertoire.descriptors[i])))))  # fmt: skip
        return gaps

    assert max(predictions_off_the_record(False)) < 1e-9  # nothing learned: the records
    assert max(predictions_off_the_record(True)) > 1e-3  # the blocked outcomes were learned


def test_two_navigations_started_in_the_same_second_get_their_own_folders(tmp_path) -> None:
    from scheduler.navigation.trials import _new_folder

    first = _new_folder(tmp_path / "navigation", "20261218-021500-u-turn")
    second = _new_folder(tmp_path / "navigation", "20261218-021500-u-turn")
    assert first.name == "20261218-021500-u-turn"
    assert second.name == "20261218-021500-u-turn-2"
    assert first.is_dir()
    assert second.is_dir()


def test_the_prior_map_reaches_the_trial_and_its_use_is_recorded(
    small_run: Path, tmp_path, monkeypatch
) -> None:
    # The map itself is tested in test_rte (this run's 3 controllers are too few to need
    # it): here, that navigation.prior_map_ridge reaches the trial's GP and that each
    # action's /episode says when the mapped prior chose it.
    from rfqd_rt.rte import RepertoireGP
    from scheduler.navigation.trials import load_repertoire, run_trial

    monkeypatch.setattr(RepertoireGP, "uses_mapped_prior",
                        property(lambda gp: gp.prior_map_ridge == 0.05))  # fmt: skip
    box = box_maze(1.5)
    repertoire, _ = load_repertoire(small_run)

    def reasons(ridge: float) -> list[str]:
        record = RunDirectory.at(tmp_path / f"ridge-{ridge}")
        config = parse_config("", [*box_trial_overrides(3), f"navigation.prior_map_ridge={ridge}"])
        run_trial(config, box, repertoire, trial=0, record_in=record)
        return [json.loads(m.data)["reason"] for m in read_recording(record.path / "run.mcap")
                .messages if m.key.endswith("/episode")]  # fmt: skip

    assert not any("mapped prior" in r for r in reasons(0.0))
    assert all(r.endswith(", mapped prior") for r in reasons(0.05))


def test_when_the_mapped_prior_has_no_clear_move_the_records_are_asked(
    small_run: Path, tmp_path, monkeypatch
) -> None:
    from rfqd_rt.rte import RepertoireGP
    from scheduler.navigation.trials import load_repertoire, run_trial

    # A map that sends every move 10 m away, out of the arena: no move is clear of a wall.
    monkeypatch.setattr(RepertoireGP, "uses_mapped_prior", property(lambda gp: True))
    away = np.array([10.0, 10.0, 0.0, 0.0])
    monkeypatch.setattr(RepertoireGP, "mean", lambda gp, *_: gp.mean_over_records() + away)
    repertoire, _ = load_repertoire(small_run)
    record = RunDirectory.at(tmp_path / "fallback")
    result = run_trial(parse_config("", box_trial_overrides(3)), box_maze(1.5), repertoire,
                       trial=0, record_in=record)  # fmt: skip
    assert result.actions == 3  # not "no controller moves without crossing a wall"
    reasons = [json.loads(m.data)["reason"] for m in read_recording(record.path / "run.mcap")
               .messages if m.key.endswith("/episode")]  # fmt: skip
    assert all(r.endswith(", records: the mapped prior had no clear move") for r in reasons)


def test_a_censored_collision_is_learned_nearer_its_prediction(
    small_run: Path, tmp_path, monkeypatch
) -> None:
    # censored_outcome itself is tested in test_rte: here, that navigation.collision_learning
    # reaches the learning of a trial whose every action touches a wall, and that what is
    # learned is the measured move pulled towards the prediction, never away from it.
    from rfqd_rt.rte import RepertoireGP
    from scheduler.navigation.trials import load_repertoire, run_trial

    learned: list[np.ndarray] = []
    observe = RepertoireGP.observe

    def spy(gp, index, outcome, **kwargs):  # type: ignore[no-untyped-def]
        learned.append(np.array(outcome))
        observe(gp, index, outcome, **kwargs)

    monkeypatch.setattr(RepertoireGP, "observe", spy)
    repertoire, _ = load_repertoire(small_run)

    def trial(censor: bool) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per action: (predicted, measured, learned) displacements."""
        learned.clear()
        record = RunDirectory.at(tmp_path / f"censor-{censor}")
        censoring = f"navigation.collision_learning={'censored' if censor else 'observed'}"
        # No blocked memory: each action's recorded prediction is then its controller's
        # own, the one it is censored against.
        config = parse_config("", [*box_trial_overrides(4), censoring,
                                   "navigation.blocked_radius_m=0"])  # fmt: skip
        result = run_trial(config, box_maze(0.17), repertoire, trial=0, record_in=record)
        assert result.collisions == result.actions == 4
        episodes = [json.loads(m.data) for m in read_recording(record.path / "run.mcap").messages
                    if m.key.endswith("/episode")]  # fmt: skip
        return [(np.array(e["predicted_descriptor_m"]), np.array(e["descriptor_m"]), v[:2])
                for e, v in zip(episodes, learned, strict=True)]  # fmt: skip

    for _, measured, got in trial(False):
        np.testing.assert_allclose(got, measured, atol=1e-9)
    actions = trial(True)
    assert any(np.linalg.norm(got - measured) > 1e-3 for _, measured, got in actions)
    for predicted, measured, got in actions:
        assert np.linalg.norm(got - predicted) <= np.linalg.norm(measured - predicted) + 1e-9


def test_a_trial_ends_when_the_robot_falls(small_run: Path, tmp_path) -> None:
    from scheduler.navigation.trials import load_repertoire, run_trial

    # Any gait tilts the body a little: with a fall limit of 0.005 rad the first action
    # is a fall, stopped early, not learned, and the trial fails for it.
    repertoire, _ = load_repertoire(small_run)
    record = RunDirectory.at(tmp_path / "fall")
    config = parse_config("", [*box_trial_overrides(5), "robot.fall_tilt_rad=0.005"])
    result = run_trial(config, box_maze(1.5), repertoire, trial=0, record_in=record)
    assert result.fell
    assert not result.success
    assert result.actions == 1
    assert result.stop_reason.startswith("fall: tilt ")
    assert result.stop_reason.endswith(" rad > 0.005 rad")
    (episode,) = [json.loads(m.data) for m in read_recording(record.path / "run.mcap").messages
                  if m.key.endswith("/episode")]  # fmt: skip
    assert episode["outcome"] == "preempted"
    assert episode["end_s"] - episode["start_s"] < config.controller.execution_s
    upright = run_trial(parse_config("", box_trial_overrides(2)), box_maze(1.5), repertoire,
                        trial=0)  # fmt: skip
    assert not upright.fell
    assert upright.actions == 2


def test_a_tipping_action_is_stopped_and_its_controller_banned(small_run: Path, tmp_path) -> None:
    from scheduler.navigation.trials import load_repertoire, run_trial

    # Any tilt counts as tipping here (above 0.001 rad and, at any rate, past the fall limit
    # within 100 s), the fall limit stays: every action is stopped, crouched from, not
    # learned, and its controller is not taken again.
    repertoire, _ = load_repertoire(small_run)
    assert len(repertoire) == 3
    tipping = ["watchdog.tip_tiers=[[0.001, 100], [0.35, 0.1]]"]
    record = RunDirectory.at(tmp_path / "tip")
    config = parse_config("", [*box_trial_overrides(3), *tipping, "imagination.tip_ban_radius=0"])
    result = run_trial(config, box_maze(1.5), repertoire, trial=0, record_in=record)
    assert not result.fell
    assert result.actions == result.tip_preemptions == 3
    assert result.stop_reason == "3 actions"
    episodes = [json.loads(m.data) for m in read_recording(record.path / "run.mcap").messages
                if m.key.endswith("/episode")]  # fmt: skip
    assert [e["outcome"] for e in episodes] == ["preempted"] * 3
    taken = [int(np.flatnonzero((repertoire.genotypes == e["genotype"]).all(axis=1))[0])
             for e in episodes]  # fmt: skip
    assert sorted(taken) == [0, 1, 2]  # each banned after it tipped
    for e, i in zip(episodes, taken, strict=True):  # nothing learned: the records
        np.testing.assert_allclose(e["predicted_descriptor_m"], repertoire.descriptors[i])
    # With a ban as wide as the genotype space the first tip bans them all.
    wide = parse_config("", [*box_trial_overrides(3), *tipping, "imagination.tip_ban_radius=5"])
    result = run_trial(wide, box_maze(1.5), repertoire, trial=0)
    assert result.actions == 1
    assert result.stop_reason.startswith("every controller is banned for tipping the robot")


def test_controllers_that_came_near_tipping_in_the_run_are_left_out(
    small_run: Path, monkeypatch, capsys
) -> None:
    import dataclasses

    import scheduler.navigation.trials as navigation

    offered: list[np.ndarray] = []
    choose = navigation.choose_action

    def spy(*args, allowed=None, **kwargs):  # type: ignore[no-untyped-def]
        offered.append(allowed.copy())
        return choose(*args, allowed=allowed, **kwargs)

    monkeypatch.setattr(navigation, "choose_action", spy)
    repertoire, _ = navigation.load_repertoire(small_run)
    with_tilts, _ = repertoire.with_recorded_paths(small_run)
    tilts = with_tilts.max_tilt_rad
    assert tilts is not None
    assert np.isfinite(tilts).all()
    limit = float(np.median(tilts))
    near = tilts > limit
    assert 0 < near.sum() < len(repertoire)
    np.testing.assert_array_equal(with_tilts.near_tipping(limit), near)
    assert not with_tilts.near_tipping(0.0).any()  # 0: off
    assert not repertoire.near_tipping(limit).any()  # nothing read: nothing known
    sub = with_tilts.subset(2, np.random.default_rng(0))  # each keeps its own tilt
    rows = [int(np.flatnonzero((with_tilts.genotypes == g).all(axis=1))[0]) for g in sub.genotypes]
    np.testing.assert_array_equal(sub.max_tilt_rad, tilts[rows])
    # A controller never recorded is kept.
    unknown = dataclasses.replace(with_tilts, max_tilt_rad=np.where(near, np.nan, tilts))
    assert not unknown.near_tipping(limit).any()

    def first_offer(rep, value: float) -> np.ndarray:
        offered.clear()
        config = parse_config("", [*box_trial_overrides(1),
                                   f"navigation.max_recorded_tilt_rad={value}"])  # fmt: skip
        navigation.run_trial(config, box_maze(1.5), rep, trial=0)
        return offered[0]

    np.testing.assert_array_equal(first_offer(with_tilts, limit), ~near)
    assert first_offer(with_tilts, 0.0).all()
    # A limit that leaves out every controller leaves out none.
    assert first_offer(with_tilts, float(tilts.min()) / 2).all()
    # The command reads the recording for it, and says how many it left out.
    code = main(["navigate", str(small_run), "--trials", "1", "--set", "navigation.max_actions=1",
                 "--set", f"navigation.max_recorded_tilt_rad={limit}"])  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    assert f"left out: {near.sum()} of {len(repertoire)} controllers tilted the robot" in out
    assert "body paths" not in out  # moves are still checked as lines
    with pytest.raises(ConfigError, match="max_recorded_tilt_rad"):
        parse_config("", ["navigation.max_recorded_tilt_rad=-0.1"])


def test_moves_are_checked_along_recorded_paths_and_then_measured_ones(
    small_run: Path, tmp_path, monkeypatch, capsys
) -> None:
    # choose_action's use of the paths is tested in test_rte, reading them in
    # test_controller_paths: here, that navigation.move_check = "path" gives the trial the
    # run's recorded paths, and that an executed controller's path becomes the one
    # measured in the trial.
    import dataclasses

    import scheduler.navigation.trials as navigation
    from replay.controller_paths import PATH_POINTS

    seen: list[np.ndarray | None] = []
    choose = navigation.choose_action

    def spy(*args, paths_m=None, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(None if paths_m is None else paths_m.copy())
        return choose(*args, paths_m=paths_m, **kwargs)

    monkeypatch.setattr(navigation, "choose_action", spy)
    repertoire, _ = navigation.load_repertoire(small_run)
    with_paths, found = repertoire.with_recorded_paths(small_run)
    assert found.found == len(repertoire)

    def trial(check: str, name: str) -> list[dict]:
        seen.clear()
        record = RunDirectory.at(tmp_path / name)
        config = parse_config("", [*box_trial_overrides(3), f"navigation.move_check={check}"])
        navigation.run_trial(config, box_maze(1.5), with_paths, trial=0, record_in=record)
        return [json.loads(m.data) for m in read_recording(record.path / "run.mcap").messages
                if m.key.endswith("/episode")]  # fmt: skip

    trial("line", "line")
    assert seen
    assert all(p is None for p in seen)
    episodes = trial("path", "path")
    assert len(seen) == len(episodes) == 3
    np.testing.assert_array_equal(seen[0], with_paths.paths_m)
    index = next(i for i, g in enumerate(with_paths.genotypes)
                 if np.array_equal(g, episodes[0]["genotype"]))  # fmt: skip
    measured = seen[1][index]
    assert measured.shape == (PATH_POINTS, 2)
    assert not np.allclose(measured, with_paths.paths_m[index])
    np.testing.assert_allclose(measured[-1], episodes[0]["descriptor_m"], atol=0.01)
    # A repertoire without recorded paths starts with none known (lines), and learns them.
    seen.clear()
    config = parse_config("", [*box_trial_overrides(2), "navigation.move_check=path"])
    navigation.run_trial(config, box_maze(1.5), dataclasses.replace(with_paths, paths_m=None),
                         trial=0)  # fmt: skip
    assert len(seen) == 2
    assert np.isnan(seen[0]).all()
    assert (~np.isnan(seen[1]).any(axis=(1, 2))).sum() == 1
    # The command says what it found.
    code = main(["navigate", str(small_run), "--trials", "1", "--set", "navigation.max_actions=1",
                 "--set", "navigation.move_check=path"])  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    assert f"found for {len(repertoire)} of {len(repertoire)} controllers" in out
