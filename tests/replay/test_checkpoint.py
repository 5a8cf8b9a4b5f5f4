"""replay.checkpoint and scheduler.resume: round trip, refusals, the run folder untouched."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy

from replay.checkpoint import (
    STATE_FILE,
    TRANSITIONS_FILE,
    CheckpointError,
    CheckpointWriter,
    read_checkpoint,
)
from replay.integrity import check_run
from replay.run_data import load_run
from replay.run_directory import RunDirectory, read_metrics
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import ADDED_KEYS, ConfigError, ExperimentConfig
from scheduler.navigation.trials import load_repertoire
from scheduler.resume import plan_resume
from scheduler.session import Session
from scheduler.simulated_run import run_simulated_session
from tests.helpers import small_rfqd_config as small_config


class FinishedRun:
    def __init__(self, directory: RunDirectory, config: ExperimentConfig, algorithm: RFQD,
                 session: Session) -> None:  # fmt: skip
        self.directory = directory
        self.config = config
        self.algorithm = algorithm
        self.session = session


def run_into(path: Path, config: ExperimentConfig) -> FinishedRun:
    sessions: list[Session] = []
    directory = RunDirectory.at(path)
    run_simulated_session(config, run_dir=directory, on_start=sessions.append)
    return FinishedRun(directory, config, sessions[0].algorithm, sessions[0])


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> FinishedRun:
    return run_into(tmp_path_factory.mktemp("run") / "r", small_config())


def snapshot(directory: Path) -> dict[str, str]:
    return {
        str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(directory.rglob("*")) if p.is_file()
    }  # fmt: skip


def copy_run(source: Path, target: Path) -> Path:
    import shutil

    shutil.copytree(source, target)
    return target


def test_round_trip_gives_identical_archives_buffer_and_predictions(finished: FinishedRun) -> None:
    live = finished.algorithm
    assert live.model is not None
    assert live.model.version >= 1
    restored = read_checkpoint(finished.directory.checkpoint_path, finished.config)
    again = restored.algorithm
    for a, b in (
        (live.archive, again.archive),
        (live.imagination.archive, again.imagination.archive),
    ):  # type: ignore[union-attr]
        sa, sb = a.state(), b.state()
        assert sa.keys() == sb.keys()
        for key in sa:
            if isinstance(sa[key], np.ndarray):
                np.testing.assert_array_equal(sa[key], sb[key])
            else:
                assert sa[key] == sb[key]
    assert len(again.imagination.archive) > 0  # type: ignore[union-attr]
    live_t, again_t = finished.session.buffer.transitions(), restored.buffer.transitions()
    for name in ("states", "actions", "next_states"):
        np.testing.assert_array_equal(getattr(live_t, name), getattr(again_t, name))
    np.testing.assert_array_equal(
        finished.session.buffer.executions(), restored.buffer.executions()
    )
    assert restored.buffer.total_added == finished.session.buffer.total_added
    states, actions = live_t.states[:20], live_t.actions[:20]
    for x, y in zip(live.model.predict(states, actions), again.model.predict(states, actions),  # type: ignore[union-attr]
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(x, y)
    assert (again.evaluations, again.trained_at, again.mode_counts) == (
        live.evaluations, live.trained_at, live.mode_counts,
    )  # fmt: skip
    # The calibration continues from the same picks (it states the same expected error).
    assert live.calibration.picks >= 1
    np.testing.assert_array_equal(again.calibration.state(), live.calibration.state())
    assert again.calibration.scale == live.calibration.scale
    # The generators continue where they were: the next decisions are the same.
    np.testing.assert_array_equal(live.qd.ask(), again.qd.ask())
    np.testing.assert_array_equal(live.imagination.propose(), again.imagination.propose())  # type: ignore[union-attr]
    progress = restored.progress
    assert progress.episodes == finished.session.episodes == 6
    assert progress.segment == 1
    assert json.loads(progress.last_episode_json)["index"] == 5  # type: ignore[arg-type]


def test_reading_never_writes(finished: FinishedRun) -> None:
    before = snapshot(finished.directory.path)
    read_checkpoint(finished.directory.checkpoint_path, finished.config)
    assert snapshot(finished.directory.path) == before


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda path: path.write_bytes(path.read_bytes()[: path.stat().st_size // 2]),
         "truncated or damaged"),
        (lambda path: path.write_bytes(path.read_bytes()[:-1] + b"\x55"), "checksum"),
        (lambda path: path.unlink(), "no checkpoint"),
    ],
    ids=["truncated", "bit flip", "missing"],
)  # fmt: skip
def test_a_damaged_checkpoint_is_refused_and_the_run_left_untouched(
    finished: FinishedRun, tmp_path: Path, damage, message: str
) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    damage(run / "checkpoint" / STATE_FILE)
    before = snapshot(run)
    with pytest.raises(CheckpointError, match=message):
        plan_resume(run, ["run.evaluations=10"])
    assert snapshot(run) == before


def _rewrite_metadata(path: Path, **changes: str) -> None:
    data = path.read_bytes()
    tensors = safetensors.numpy.load(data)
    header = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")])
    path.write_bytes(safetensors.numpy.save(tensors, metadata=header["__metadata__"] | changes))


def test_a_checkpoint_of_another_format_version_is_refused(
    finished: FinishedRun, tmp_path: Path
) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    _rewrite_metadata(run / "checkpoint" / STATE_FILE, format_version="99")
    before = snapshot(run)
    with pytest.raises(CheckpointError, match="format version 99"):
        plan_resume(run, [])
    assert snapshot(run) == before


def test_a_checkpoint_of_another_configuration_is_refused(
    finished: FinishedRun, tmp_path: Path
) -> None:
    with pytest.raises(CheckpointError, match=r"another configuration: archive\.k = 15"):
        read_checkpoint(finished.directory.checkpoint_path, small_config("archive.k=3"))
    # The same through a config.toml edited by hand after the run.
    run = copy_run(finished.directory.path, tmp_path / "copy")
    config = run / "config.toml"
    config.write_text(config.read_text().replace("hidden_units = 32", "hidden_units = 64"))
    before = snapshot(run)
    with pytest.raises(CheckpointError, match=r"model\.hidden_units = 32 in the checkpoint"):
        plan_resume(run, [])
    assert snapshot(run) == before


def test_a_key_added_after_the_run_was_recorded_keeps_its_value_from_before(
    finished: FinishedRun, tmp_path: Path
) -> None:
    # A run recorded before model.mirror_augment existed: neither its checkpoint's config
    # nor its config.toml names the key, and it trained without mirror images.
    assert ADDED_KEYS["model.mirror_augment"] is False
    run = copy_run(finished.directory.path, tmp_path / "copy")
    state = run / "checkpoint" / STATE_FILE
    data = state.read_bytes()
    header = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")])
    recorded = json.loads(header["__metadata__"]["config"])
    del recorded["model"]["mirror_augment"]
    _rewrite_metadata(state, config=json.dumps(recorded))
    config = run / "config.toml"
    lines = config.read_text().splitlines(keepends=True)
    config.write_text("".join(x for x in lines if not x.startswith("mirror_augment")))
    # Resumed, it goes on without them, whatever the key's default is today.
    assert plan_resume(run, []).config.model.mirror_augment is False
    read_checkpoint(run / "checkpoint", small_config("model.mirror_augment=false"))
    with pytest.raises(
        CheckpointError,
        match=r"model\.mirror_augment = False in the checkpoint, True now",
    ):
        read_checkpoint(run / "checkpoint", small_config("model.mirror_augment=true"))
    # What reads a finished run reads it under the same rule: navigate's repertoire, the
    # report's config and rfqd-rt check's replay of the archive (all refused such a run).
    assert RunDirectory(run).recorded_config().model.mirror_augment is False
    repertoire, _ = load_repertoire(run)
    assert len(repertoire.descriptors) == len(finished.algorithm.archive)
    assert load_run(run).config.model.mirror_augment is False
    assert not [p for p in check_run(run).problems if "checkpoint" in p]


def test_a_truncated_transition_log_is_refused(finished: FinishedRun, tmp_path: Path) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    log = run / "checkpoint" / TRANSITIONS_FILE
    log.write_bytes(log.read_bytes()[:-8])
    with pytest.raises(CheckpointError, match="log is truncated"):
        read_checkpoint(run / "checkpoint", finished.config)


def test_rows_past_the_commit_point_are_ignored_then_cut(
    finished: FinishedRun, tmp_path: Path
) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    log = run / "checkpoint" / TRANSITIONS_FILE
    committed = log.stat().st_size
    with log.open("ab") as f:  # an execution whose checkpoint never committed
        f.write(np.ones((3, 87)).tobytes())
    checkpoint = read_checkpoint(run / "checkpoint", finished.config)
    assert len(checkpoint.buffer) == len(finished.session.buffer)
    CheckpointWriter(run / "checkpoint", finished.config, resume_from=checkpoint)
    assert log.stat().st_size == committed


def test_resume_refuses_keys_the_state_depends_on_and_lists_changes(finished: FinishedRun) -> None:
    with pytest.raises(ConfigError, match=r"zones\.beta_m cannot change in a resumed run"):
        plan_resume(finished.directory.path, ["zones.beta_m=0.2"])
    plan = plan_resume(finished.directory.path, ["run.evaluations=9", "run.speed=2.0"])
    assert plan.changes == [
        "run.evaluations = 9 (recorded: 6)", "run.speed = 2.0 (recorded: inf)",
    ]  # fmt: skip
    assert plan.config.run.evaluations == 9


def test_a_resumed_run_continues_numbering_time_and_pose(
    finished: FinishedRun, tmp_path: Path
) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    plan = plan_resume(run, ["run.evaluations=8"])
    before = plan.checkpoint.progress
    sessions: list[Session] = []
    indices: list[int] = []
    starts = []
    summary = run_simulated_session(
        plan.config, run_dir=plan.directory, resume=plan.checkpoint, on_start=sessions.append,
        on_episode=lambda report: (indices.append(report.index), starts.append(report.start)),
    )  # fmt: skip
    assert summary.evaluations == 8
    assert indices == [6, 7]
    first = starts[0]  # where the first segment's robot stood, within the estimator's noise
    assert abs(first.x_m - before.last_pose.x_m) < 0.03
    assert abs(first.y_m - before.last_pose.y_m) < 0.03
    rows = read_metrics(plan.directory.metrics_path)
    assert [int(r["episode"]) for r in rows] == list(range(8))
    times = [float(r["run_time_s"]) for r in rows]
    assert times == sorted(times)
    assert times[6] > before.run_time_s
    assert [p.name for p in plan.directory.segments()] == ["run.mcap", "run-2.mcap"]
    assert (plan.directory.path / "config-2.toml").is_file()
    assert read_checkpoint(plan.directory.checkpoint_path, plan.config).progress.segment == 2


def test_the_last_episode_is_restored_when_the_crash_beat_its_row(
    finished: FinishedRun, tmp_path: Path
) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    metrics = run / "metrics.csv"
    lines = metrics.read_text().splitlines(keepends=True)
    metrics.write_text("".join(lines[:-1]))  # killed after the checkpoint, before the row
    plan = plan_resume(run, ["run.evaluations=7"])
    run_simulated_session(plan.config, run_dir=plan.directory, resume=plan.checkpoint)
    assert [int(r["episode"]) for r in read_metrics(metrics)] == list(range(7))


def test_the_concurrent_schedule_checkpoints_under_the_learners_lock(tmp_path: Path) -> None:
    config = small_config("run.schedule=concurrent")
    run = run_into(tmp_path / "r", config)
    assert run.session.learner is not None
    restored = read_checkpoint(run.directory.checkpoint_path, config)
    assert restored.algorithm.evaluations == run.algorithm.evaluations == 6
    assert restored.progress.episodes == 6
    assert restored.buffer.total_added == run.session.buffer.total_added


def test_the_run_clock_continues_from_the_checkpoint_from_construction_on() -> None:
    """A resumed session's run time (the recorder's log time) is right even for what is
    recorded before run() starts: on a wall-clock loop, loop.time() is far from 0."""
    import asyncio

    from replay.checkpoint import RunProgress
    from rfqd_rt.pose import Pose2D

    config = small_config()
    progress = RunProgress(episodes=3, preempted=0, run_time_s=100.0, frame_origin=Pose2D(0, 0, 0),
                           last_pose=Pose2D(0, 0, 0), segment=1)  # fmt: skip

    async def main() -> float:
        session = Session(config=config, robot=None, mocap=None, algorithm=RFQD(config),  # type: ignore[arg-type]
                          resume=progress)  # fmt: skip
        return session.run_time_s()

    assert asyncio.run(main()) == pytest.approx(100.0, abs=0.5)


def test_a_concurrent_run_resumes_with_its_model_and_predicts_the_same(tmp_path: Path) -> None:
    """The learner of a resumed run starts from the checkpoint's model (same version, same
    predictions), in the concurrent schedule (issue 14: resume crashed there)."""
    from rfqd_rt.learning import ModelLearner

    config = small_config("run.schedule=concurrent", "run.evaluations=7")
    directory = RunDirectory.at(tmp_path / "run")
    run_simulated_session(config, run_dir=directory)
    checkpoint = read_checkpoint(directory.checkpoint_path, config)
    version = checkpoint.algorithm.model_version
    assert version >= 2
    weights = (directory.checkpoint_path / f"model-v{version}.safetensors").read_bytes()
    saved = ModelLearner(config, lambda: checkpoint.algorithm.archive)
    saved.model.load_bytes(weights)
    plan = plan_resume(directory.path, [("run.evaluations", 8)])
    sessions: list[Session] = []
    summary = run_simulated_session(
        plan.config, run_dir=plan.directory, resume=plan.checkpoint, on_start=sessions.append
    )
    assert summary.evaluations == 8
    node = sessions[0].learner_node
    assert node is not None
    assert node._state is not None
    live = node._state.core  # the node's own model side, as the sync left it (no retraining)
    assert live.model_version == version
    states = checkpoint.buffer.transitions().states[:8]
    genotypes = checkpoint.algorithm.archive.genotypes[:4]
    expected = saved.model.rollout(states[0], genotypes)
    got = live.learner.model.rollout(states[0], genotypes)
    np.testing.assert_array_equal(got.descriptors, expected.descriptors)
    np.testing.assert_array_equal(got.disagreement, expected.disagreement)


def _flip(path: Path, at: float = 0.5, count: int = 4096) -> None:
    """Flip ``count`` bytes in the middle of ``path`` (damage, not truncation)."""
    data = bytearray(path.read_bytes())
    start = int(len(data) * at)
    for i in range(start, min(len(data), start + count)):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def test_damaged_weights_are_refused_in_one_line(finished: FinishedRun, tmp_path: Path) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    (weights,) = (run / "checkpoint").glob("model-v*.safetensors")
    _flip(weights)
    with pytest.raises(CheckpointError, match=rf"{weights.name} is damaged"):
        read_checkpoint(run / "checkpoint", finished.config)


def test_a_damaged_transitions_log_is_refused_in_one_line(
    finished: FinishedRun, tmp_path: Path
) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    _flip(run / "checkpoint" / TRANSITIONS_FILE, count=64)
    with pytest.raises(CheckpointError, match=r"transitions.f64 is damaged \(rows"):
        read_checkpoint(run / "checkpoint", finished.config)


def test_an_unreadable_checkpoint_is_one_line(finished: FinishedRun, tmp_path: Path) -> None:
    run = copy_run(finished.directory.path, tmp_path / "copy")
    state = run / "checkpoint" / STATE_FILE
    state.unlink()
    state.mkdir()  # reading it fails as an unreadable file does, whoever runs the test
    with pytest.raises(CheckpointError, match="cannot read the checkpoint"):
        read_checkpoint(run / "checkpoint", finished.config)


def test_the_transitions_log_stays_bounded_and_reads_back_the_buffer(tmp_path: Path) -> None:
    from replay.buffer import TransitionBuffer
    from replay.checkpoint import COMPACT_AT, RunProgress
    from rfqd_rt.pose import Pose2D
    from rfqd_rt.transitions import Transitions

    config = small_config("model.buffer_capacity=100")
    algorithm = RFQD(config)
    buffer = TransitionBuffer(100)
    writer = CheckpointWriter(tmp_path / "checkpoint", config, fsync=False)
    rng = np.random.default_rng(0)
    for execution in range(12):  # 12 x 30 rows through a buffer of 100
        rows = Transitions(rng.random((30, 37)), rng.random((30, 24)), rng.random((30, 37)))
        buffer.add(rows, execution)
        progress = RunProgress(execution + 1, 0, 5.0 * execution, Pose2D(0, 0, 0),
                               Pose2D(0, 0, 0), 1)  # fmt: skip
        writer.write(algorithm, buffer, progress)
        logs = list((tmp_path / "checkpoint").glob("transitions*.f64"))
        assert len(logs) == 1
        assert logs[0].stat().st_size <= (COMPACT_AT * 100 + 30) * (1 + 37 + 24 + 37) * 8
    back = read_checkpoint(tmp_path / "checkpoint", config)
    assert back.log_generation > 0
    assert len(back.buffer) == len(buffer) == 100
    np.testing.assert_array_equal(back.buffer.rows(back.buffer.first_row, 100)[0].states,
                                  buffer.rows(buffer.first_row, 100)[0].states)  # fmt: skip
