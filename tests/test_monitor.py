"""scheduler.monitor.MonitorView: what the live view shows of what it received."""

from __future__ import annotations

from rfqd_rt import messages as msg
from scheduler.monitor import MonitorView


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
        msg.LearnerStatusMessage(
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
