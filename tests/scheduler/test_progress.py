"""scheduler.progress: log lines off a terminal, a redrawn status line on one."""

from __future__ import annotations

import dataclasses
import io

import numpy as np

from rfqd_rt.algorithm import Plan, TellReport
from rfqd_rt.archive import AddResult, AddStatus, ArchiveMetrics
from rfqd_rt.messages import PoseMessage, SafetyMessage
from rfqd_rt.pose import Pose2D
from rfqd_rt.recovery import Mode
from scheduler.episode import EpisodeReport
from scheduler.execution import ExecutionTrace
from scheduler.progress import ProgressPrinter, format_episode, format_status


def report(index: int) -> EpisodeReport:
    empty = np.zeros((0, 12))
    trace = ExecutionTrace(
        0.0, 5.0, True, np.zeros(0), empty, empty, empty, np.zeros((0, 37)), 0, 0.0
    )
    plan = Plan(
        genotype=np.zeros(24), mode=Mode.EXPLORE, reason="bsp",
        predicted_descriptor=np.array([0.1, -0.1]),
    )  # fmt: skip
    return EpisodeReport(
        index=index,
        plan=plan,
        start=Pose2D(0.0, 0.0, 0.0),
        end=Pose2D(0.3, 0.4, 0.1),
        descriptor=np.array([0.1, -0.2]),
        fitness=-0.5,
        trace=trace,
        told=TellReport(AddResult(AddStatus.ADDED, 0, 0), Mode.EXPLORE),
        metrics=ArchiveMetrics(
            size=3, coverage=0.0125, max_fitness=-0.1, mean_fitness=-1.0, qd_score=8.2
        ),
        model_version=2,
    )


def test_off_a_terminal_each_execution_is_one_complete_line() -> None:
    out = io.StringIO()
    printer = ProgressPrinter(out, live=False)
    printer.episode(report(0))
    printer.episode(report(1))
    printer.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[1].startswith("eval    2  explore bsp ")
    assert (
        "descriptor (+0.100, -0.200) m (predicted +0.100, -0.100)  fitness -0.500  added"
        in lines[1]
    )
    assert (
        "evals 2  archive 3  coverage 1.2%  QD score 8.2  max fitness -0.100  model v2  "
        "0.500 m from centre" in lines[1]
    )
    assert "\r" not in out.getvalue()


def test_a_model_pick_states_its_expected_error() -> None:
    picked = report(0)
    plan = dataclasses.replace(picked.plan, disagreement=0.04, disagreement_scale=2.5)
    line = format_episode(dataclasses.replace(picked, plan=plan))
    assert "(predicted +0.100, -0.100 +- 0.100)  fitness" in line  # 0.04 x 2.5
    uncalibrated = dataclasses.replace(plan, disagreement_scale=None)
    line = format_episode(dataclasses.replace(picked, plan=uncalibrated))
    assert "(predicted +0.100, -0.100)  fitness" in line


def test_on_a_terminal_the_status_line_is_redrawn() -> None:
    out = io.StringIO()
    printer = ProgressPrinter(out, live=True)
    printer.episode(report(0))
    printer.episode(report(1))
    text = out.getvalue()
    assert text.count("\r\x1b[K") == 2
    assert not text.endswith("\n")  # the status line waits to be redrawn
    printer.close()
    assert out.getvalue().endswith("m from centre\n")


def _zone_exit(t: float, x: float) -> SafetyMessage:
    return SafetyMessage(
        time_s=t, event="zone_exit", cause="outside the exploration zone",
        pose=PoseMessage(x_m=x, y_m=0.0, yaw_rad=0.0), distance_from_centre_m=x,
    )  # fmt: skip


def test_zone_exits_are_one_line_per_execution_other_events_at_once() -> None:
    out = io.StringIO()
    printer = ProgressPrinter(out, live=False)
    for k in range(7):  # recovery wandering over the ring: a burst of crossings
        printer.safety(_zone_exit(1.0 + k, 0.5 + 0.01 * k))
    printer.episode(report(0))
    printer.safety(_zone_exit(9.0, 0.52))
    printer.safety(SafetyMessage(time_s=10.0, event="stop", cause="fell over"))
    printer.close()
    lines = out.getvalue().splitlines()
    assert lines[0] == (
        "safety zone_exit x7 t=1.00-7.00 s, last: outside the exploration zone at "
        "(+0.560, +0.000) m"
    )
    assert lines[1].startswith("eval    1 ")
    assert lines[2].startswith("safety zone_exit t=9.00 s: outside the exploration zone")
    assert lines[3] == "safety stop t=10.00 s: fell over"
    assert len(lines) == 4


def test_the_status_counts_real_evaluations_not_executions() -> None:
    import dataclasses

    # The 10th execution, after 3 the watchdog preempted: 7 real evaluations.
    line = format_status(dataclasses.replace(report(9), evaluations=7))
    assert line.startswith("evals 7  archive 3")
