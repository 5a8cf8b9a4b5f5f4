"""scheduler.tools.monitor.MonitorView: what the live view shows of what it received."""

from __future__ import annotations

from rfqd_rt import messages as msg
from scheduler.protocol import learner as proto
from scheduler.tools.monitor import MonitorView


def status(**fields) -> msg.StatusMessage:  # type: ignore[no-untyped-def]
    base = {
        "time_s": 10.0, "heartbeat": 3, "mode": "explore", "evaluations": 12, "preempted": 1,
        "uptime_s": 60.0, "model_version": 2, "dropped_messages": 0,
    }  # fmt: skip
    return msg.StatusMessage(**{**base, **fields})


def test_the_view_says_when_the_learner_is_lost_and_what_the_node_does() -> None:
    view = MonitorView("qutee", ["tcp/127.0.0.1:7447"])
    view.update("status", status(learner="ready", learner_activity="training"))
    view.update(
        "learner/status",
        proto.LearnerStatusMessage(
            learner="gpu-box-41", session="abc", activity="training", model_version=2,
            buffer_rows=600, archive_size=9, candidates=120, jobs=44, dropped_messages=0,
        ),
    )  # fmt: skip
    text = view.render()
    assert "learner ready (training)" in text
    assert "node gpu-box-41: training, model v2, 600 transitions" in text
    view.update("status", status(learner="lost", learner_activity="idle"))
    assert "learner lost" in view.render()


def test_a_variant_without_a_model_shows_no_learner() -> None:
    view = MonitorView("qutee", ["tcp/127.0.0.1:7447"])
    view.update("status", status(model_version=0))
    assert "learner" not in view.render()


def test_the_fleet_view_has_one_line_per_robot_and_counts_what_it_cannot_read() -> None:
    from scheduler.tools.monitor import FleetView

    view = FleetView(["tcp/127.0.0.1:7447"])
    assert "waiting for daemons" in view.render()
    for robot, evaluations in (("arena-b", 7), ("arena-a", 3)):
        status = msg.StatusMessage(
            time_s=1.0, heartbeat=1, mode="explore", evaluations=evaluations, preempted=0,
            uptime_s=61.0, model_version=0, dropped_messages=0,
        )  # fmt: skip
        view.update(f"rfqd/{robot}/status", status.model_dump_json().encode())
    archive = msg.ArchiveMessage(
        evaluations=3, size=2, coverage=0.05, qd_score=4.5, max_fitness=-0.1, mean_fitness=-0.2
    )
    view.update("rfqd/arena-a/archive", archive.model_dump_json().encode())
    view.update("rfqd/arena-a/status", b"{not json")
    shared = proto.FleetArchiveMessage(
        robot="arena-a", episode=2, evaluations=10, robots={"arena-a": 3, "arena-b": 7},
        size=6, coverage=0.1, qd_score=9.5, max_fitness=None,
    )  # fmt: skip
    view.update("rfqd/lab/fleet/archive", shared.wire)
    lines = view.render().splitlines()
    assert lines[-1].startswith("lab")
    assert "shared archive of 2 robots: 10 evaluations  archive 6" in lines[-1]
    assert lines[0].startswith("rfqd-rt monitor --all: 2 robots")
    assert lines[1].startswith("arena-a")
    assert "3 evaluations" in lines[1]
    assert "QD 4.5" in lines[1]
    assert lines[2].startswith("arena-b")
    assert "7 evaluations" in lines[2]
    assert view.dropped == 1
