"""bench/diagnostics/tip_rule.py: the watchdog's tipping rule replayed over recorded states."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from replay.mcap_file import McapRecorder
from rfqd_rt.config import ExperimentConfig
from tests.helpers import bench_module


def tip_rule_module():  # type: ignore[no-untyped-def]
    return bench_module("tip_rule")


def states(t0_s: float, tilts: list[float], rates: list[float]) -> list[dict]:
    """``/state`` messages 0.04 s apart (25 Hz, as recorded) from ``t0_s``."""
    return [
        {"time_s": t0_s + 0.04 * i, "tilt_rad": tilt, "tilt_rate_rad_s": rate, "coasting_s": 0.0}
        for i, (tilt, rate) in enumerate(zip(tilts, rates, strict=True))
    ]


def test_falls_wobbles_and_steady_walks_are_told_apart() -> None:
    tip = tip_rule_module()
    recorded = (
        states(0.0, [0.1, 0.2, 0.3], [0.0, 0.5, 0.5])  # steady: never preempted
        + states(10.0, [0.3, 0.55, 0.4], [1.0, 2.5, -3.0])  # a wobble it would preempt
        + states(20.0, [0.3, 0.6, 0.9, 1.2], [2.0, 3.0, 3.0, 3.0])  # a fall, caught first
        + states(30.0, [0.2, 0.45, 1.1], [0.0, 15.0, 25.0])  # a fall too fast for it
        + states(40.0, [0.3, 0.8, 0.9], [0.0, 3.0, 3.0])  # not exploring: not counted
    )  # fmt: skip
    explorations = [(0.0, 5.0), (10.0, 15.0), (20.0, 25.0), (30.0, 35.0)]
    config = ExperimentConfig()
    on = tip.replay(config, recorded, explorations, min_tilt_rad=0.5, horizon_s=0.25)
    assert (on.explorations, on.preempted, on.falls, on.caught) == (4, 2, 2, 1)
    # A higher threshold lets the wobble pass, and catches the first fall later (0.9 rad).
    high = tip.replay(config, recorded, explorations, min_tilt_rad=0.7, horizon_s=0.25)
    assert (high.preempted, high.falls, high.caught) == (1, 2, 1)
    # Off (horizon 0): nothing is preempted, the falls are only counted.
    off = tip.replay(config, recorded, explorations, min_tilt_rad=0.5, horizon_s=0.0)
    assert (off.preempted, off.falls, off.caught) == (0, 2, 0)
    # The fast tier (0.4 rad, 0.1 s: 6 rad/s and more) catches the fall too fast for it.
    fast = tip.replay(config, recorded, explorations, min_tilt_rad=0.5, horizon_s=0.25,
                      fast_tilt_rad=0.4, fast_horizon_s=0.1)  # fmt: skip
    assert (fast.preempted, fast.falls, fast.caught) == (3, 2, 2)


def test_executions_near_an_earlier_tipper_are_counted_apart() -> None:
    tip = tip_rule_module()

    def record(first_gene: float, tipped: bool, added: bool = False) -> dict:
        genotype = np.full(24, 0.5)
        genotype[0] = first_gene
        return {"genotype": genotype, "tipped": tipped, "added": added}

    records = [
        record(0.50, False, added=True),  # before any tipper: counted with the others
        record(0.10, True),  # the first tipper
        record(0.15, True),  # 0.05 from it: near, tipped
        record(0.25, False, added=True),  # 0.10 from the second: near, added
        record(0.90, False),  # far from both
    ]
    n = tip.neighbourhood(records, 0.12)
    assert (n.near, n.near_tipped, n.near_added, n.others, n.others_tipped) == (2, 1, 1, 3, 1)
    # A smaller radius: the third is 0.10 from the second tipper, no longer near.
    small = tip.neighbourhood(records, 0.08)
    assert (small.near, small.near_tipped, small.near_added) == (1, 1, 0)


def _write_segment(path: Path, messages: list[tuple[str, dict]]) -> None:
    recorder = McapRecorder(path)
    for topic, data in messages:
        t = data.get("time_s", data.get("end_s", 0.0))
        recorder.record(f"rfqd/qutee/{topic}", json.dumps(data).encode(), schema_name=topic,
                        schema="{}", log_time_s=t, publish_time_s=t)  # fmt: skip
    recorder.close()


def test_a_resumed_runs_segments_are_all_read(tmp_path: Path) -> None:
    """A resumed run records ``run-2.mcap`` with its run time from 0 again: both segments
    count, and the second's states are matched to its own executions, not the first's."""
    tip = tip_rule_module()
    (tmp_path / "config.toml").write_text("")

    def episode(start_s: float, outcome: str, genotype_first: float) -> dict:
        return {
            "mode": "explore", "start_s": start_s, "end_s": start_s + 5.0, "outcome": outcome,
            "verdict": "added", "genotype": [genotype_first] * 24,
        }  # fmt: skip

    def state(time_s: float, tilt: float, rate: float) -> tuple[str, dict]:
        return ("state", {"time_s": time_s, "tilt_rad": tilt, "tilt_rate_rad_s": rate,
                          "coasting_s": 0.0})  # fmt: skip

    tipping = {"event": "preemption", "cause": "tipping: 0.6 rad", "time_s": 12.0}
    _write_segment(tmp_path / "run.mcap", [
        state(1.0, 0.1, 0.0), ("episode", episode(1.0, "completed", 0.1)),
        state(11.0, 0.3, 0.5), ("episode", episode(11.0, "completed", 0.2)),
    ])  # fmt: skip
    _write_segment(tmp_path / "run-2.mcap", [  # the same run times again
        state(11.0, 0.6, 3.0), ("safety", tipping), ("episode", episode(11.0, "preempted", 0.3)),
    ])  # fmt: skip
    states, windows = tip._states_and_explorations(tmp_path)
    assert len(states) == 3
    assert len(windows) == 3
    r = tip.replay(ExperimentConfig(), states, windows, min_tilt_rad=0.5, horizon_s=0.4)
    assert (r.explorations, r.preempted) == (3, 1)  # the tipping state is the 2nd segment's
    records = tip.exploring_records(tmp_path)
    assert [rec["tipped"] for rec in records] == [False, False, True]


def test_a_folder_without_a_recording_is_refused(tmp_path: Path) -> None:
    tip = tip_rule_module()
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        tip.recordings(tmp_path)
    (tmp_path / "config.toml").write_text("")
    with pytest.raises(FileNotFoundError, match=r"no run\.mcap"):
        tip.recordings(tmp_path)
