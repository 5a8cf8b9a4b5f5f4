"""replay.controller_paths: each controller's body path and largest tilt from a run's
recording."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from replay.controller_paths import (
    PATH_POINTS,
    genotype_key,
    path_in_start_frame,
    recorded_paths,
)
from replay.mcap_file import read_recording
from replay.run_directory import RunDirectory
from scheduler.navigation.trials import load_repertoire
from tests.helpers import small_recorded_run


def test_a_path_is_resampled_in_time_in_its_start_frame() -> None:
    # Facing +y from (1, 1), moving along +y at 0.1 m/s for 2 s: straight ahead.
    times = np.linspace(10.1, 12.0, 20)
    xy = np.column_stack([np.full(20, 1.0), 1.0 + 0.1 * (times - 10.0)])
    path = path_in_start_frame(times, xy, (1.0, 1.0, math.pi / 2), 10.0, 12.0, points=4)
    assert path is not None
    np.testing.assert_allclose(path, [[0.05, 0.0], [0.1, 0.0], [0.15, 0.0], [0.2, 0.0]],
                               atol=1e-12)  # fmt: skip
    assert path_in_start_frame(np.array([]), np.zeros((0, 2)), (0, 0, 0), 0.0, 5.0) is None


def test_a_genotype_keeps_its_key_through_json() -> None:
    g = np.random.default_rng(0).random(24)
    assert genotype_key(json.loads(json.dumps(g.tolist()))) == genotype_key(g)
    assert genotype_key(g + 1e-12) != genotype_key(g)


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory) -> Path:
    return small_recorded_run(tmp_path_factory.mktemp("paths") / "run", 6)


def test_every_elite_gets_the_path_of_its_last_completed_execution(recorded_run: Path) -> None:
    repertoire, _ = load_repertoire(recorded_run)
    recording = RunDirectory.existing(recorded_run).segments()
    found = recorded_paths(recording, repertoire.genotypes)
    assert found.paths_m.shape == (len(repertoire), PATH_POINTS, 2)
    assert found.found == len(repertoire)
    # Each path ends where its execution ended: the elite's descriptor (map-elites keeps
    # the measurement as it is), within the recorded /state's 25 Hz and the estimate's own
    # smoothing at the end (1-2 cm).
    np.testing.assert_allclose(found.paths_m[:, -1], repertoire.descriptors, atol=0.02)
    # And it is the body's path in its start frame: every point lies on the polyline of the
    # /state poses of the elite's last completed execution.
    messages = read_recording(recording[0]).messages
    states = [json.loads(m.data) for m in messages if m.key.endswith("/state")]
    episodes = [json.loads(m.data) for m in messages if m.key.endswith("/episode")]
    first = genotype_key(repertoire.genotypes[0])
    done = [e for e in episodes if e["outcome"] == "completed"]
    last = [e for e in done if genotype_key(e["genotype"]) == first][-1]
    start = last["start"]
    c, s = math.cos(start["yaw_rad"]), math.sin(start["yaw_rad"])
    poses = np.array([
        (c * (st["pose"]["x_m"] - start["x_m"]) + s * (st["pose"]["y_m"] - start["y_m"]),
         -s * (st["pose"]["x_m"] - start["x_m"]) + c * (st["pose"]["y_m"] - start["y_m"]))
        for st in states if last["start_s"] < st["time_s"] <= last["end_s"]
    ])  # fmt: skip
    assert len(poses) > PATH_POINTS
    a, b = poses[:-1], poses[1:]
    for point in found.paths_m[0]:
        t = np.clip(((point - a) * (b - a)).sum(1) / np.maximum(((b - a) ** 2).sum(1), 1e-12),
                    0.0, 1.0)  # fmt: skip
        assert np.hypot(*(a + t[:, None] * (b - a) - point).T).min() < 1e-6
    # A genotype never executed, and a recording that is not there, give nothing.
    never = recorded_paths([*recording, recorded_run / "run-9.mcap"], np.full((1, 24), 0.5))
    assert never.found == 0
    assert np.isnan(never.paths_m).all()
    assert np.isnan(never.max_tilt_rad).all()


def test_every_elite_gets_the_largest_tilt_of_its_completed_executions(
    recorded_run: Path,
) -> None:
    repertoire, _ = load_repertoire(recorded_run)
    recording = RunDirectory.existing(recorded_run).segments()
    found = recorded_paths(recording, repertoire.genotypes)
    assert found.max_tilt_rad.shape == (len(repertoire),)
    messages = read_recording(recording[0]).messages
    states = [json.loads(m.data) for m in messages if m.key.endswith("/state")]
    episodes = [json.loads(m.data) for m in messages if m.key.endswith("/episode")]
    for genotype, tilt_rad in zip(repertoire.genotypes, found.max_tilt_rad, strict=True):
        # Over every completed execution of it (a preempted one is left out).
        runs = [e for e in episodes if e["outcome"] == "completed"
                and genotype_key(e["genotype"]) == genotype_key(genotype)]  # fmt: skip
        expected = max(st["tilt_rad"] for e in runs for st in states
                       if e["start_s"] < st["time_s"] <= e["end_s"])  # fmt: skip
        assert tilt_rad == pytest.approx(expected, abs=1e-12)
    assert (found.max_tilt_rad > 0).all()  # a walking body rocks


def test_a_fleets_repertoire_gets_every_robots_recorded_paths(
    recorded_run: Path, tmp_path: Path
) -> None:
    import shutil

    from scheduler.fleet.launch import FleetPlan

    fleet = tmp_path / "fleet"
    fleet.mkdir()
    shutil.copytree(recorded_run, fleet / "f-1")
    small_recorded_run(fleet / "f-2", 6, "run.seed=5")
    FleetPlan(robots=2, name="f", listen="tcp/127.0.0.1:7999", run_dir=fleet).save()
    repertoire, _ = load_repertoire(fleet)
    own = [len(load_repertoire(fleet / name)[0]) for name in ("f-1", "f-2")]
    assert len(repertoire) > max(own)  # both robots' elites are in it
    with_paths, found = repertoire.with_recorded_paths(fleet)
    assert found.found == len(repertoire)
    assert with_paths.paths_m is not None
    np.testing.assert_allclose(with_paths.paths_m[:, -1], repertoire.descriptors, atol=0.02)
