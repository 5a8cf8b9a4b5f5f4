"""What a run prints: one line per execution and, on a terminal, a live status line.

On a terminal the status line (evaluations, archive size, coverage, QD score, best fitness,
distance from centre) stays at the bottom and is redrawn after every execution, with the
execution lines scrolling above it. Elsewhere (a pipe, a log file) each execution line ends
with the same status, so a log holds everything.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TextIO

from rfqd_rt.messages import SafetyMessage
from rfqd_rt.transitions import TrainReport
from scheduler.episode import EpisodeReport

__all__ = ["ProgressPrinter", "format_episode", "format_status", "format_training"]

_CLEAR_LINE = "\r\x1b[K"


def format_episode(report: EpisodeReport) -> str:
    bd = report.descriptor
    plan = report.plan
    verdict = report.verdict.status.value if report.verdict is not None else "preempted"
    predicted = ""
    if plan.predicted_descriptor is not None:
        p = plan.predicted_descriptor
        # A model pick also states how far off the model expects to be (its disagreement
        # times the online calibration's factor, rfqd_rt.calibration).
        expected = ""
        if plan.disagreement is not None and plan.disagreement_scale is not None:
            expected = f" +- {plan.disagreement * plan.disagreement_scale:.3f}"
        predicted = f" (predicted {p[0]:+.3f}, {p[1]:+.3f}{expected})"
    return (
        f"eval {report.index + 1:4d}  {plan.mode.value:7s} {plan.reason:18s} "
        f"descriptor ({bd[0]:+.3f}, {bd[1]:+.3f}) m{predicted}  "
        f"fitness {report.fitness:+.3f}  {verdict:8s}  "
        f"at ({report.end.x_m:+.3f}, {report.end.y_m:+.3f}) m, yaw {report.end.yaw_rad:+.2f} rad"
    )


def format_training(report: TrainReport, version: int | None = None) -> str:
    return (
        f"model trained on {report.transitions} transitions in {report.duration_s:.1f} s "
        f"({report.epochs} epochs, holdout NLL {report.holdout_nll_before:+.2f} -> "
        f"{report.holdout_nll:+.2f}, MSE {report.holdout_mse:.3f})"
    )


def format_status(report: EpisodeReport) -> str:
    m = report.metrics
    # Real evaluations, as run.evaluations counts them: fewer than the executions (the
    # line's "eval N") once the watchdog has preempted some.
    evaluations = report.index + 1 if report.evaluations is None else report.evaluations
    return (
        f"evals {evaluations}  archive {m.size}  coverage {100 * m.coverage:.1f}%  "
        f"QD score {m.qd_score:.1f}  max fitness {m.max_fitness:+.3f}  "
        f"model v{report.model_version}  "
        f"{report.distance_from_centre_m:.3f} m from centre"
    )


class ProgressPrinter:
    """Prints episodes to ``out``; ``live`` (default: ``out`` is a terminal) keeps a status line."""

    def __init__(self, out: TextIO, *, live: bool | None = None) -> None:
        self._out = out
        self._live = out.isatty() if live is None else live
        self._status_shown = False
        self._learner: str | None = None  # its state, shown while it is not ready
        # Message times are the loop's clock (the host's on hardware): lines show run time.
        self.run_time_of: Callable[[float], float] = lambda loop_time_s: loop_time_s
        # Zone exits come in bursts (recovery wandering over the ring crosses it again and
        # again: 30 of the 62 lines of a 30-execution `make run`); one summary line per
        # execution instead. Every event stays on the bus and in the recording.
        self._zone_exits: list[SafetyMessage] = []

    def episode(self, report: EpisodeReport) -> None:
        self._zone_exit_summary()
        status = format_status(report)
        if self._learner not in (None, "ready"):
            status += f"  learner {self._learner}"
        if self._live:
            self._out.write(f"{_CLEAR_LINE}{format_episode(report)}\n{status}")
            self._status_shown = True
        else:
            self._out.write(f"{format_episode(report)}  |  {status}\n")
        self._out.flush()

    def safety(self, message: SafetyMessage) -> None:
        if message.event == "zone_exit":
            self._zone_exits.append(message)
            return
        self._zone_exit_summary()
        t = self.run_time_of(message.time_s)
        self._line(f"safety {message.event} t={t:.2f} s: {message.cause}{_where(message)}")

    def _zone_exit_summary(self) -> None:
        """One line for the zone exits since the last line about the run, if any."""
        exits, self._zone_exits = self._zone_exits, []
        if not exits:
            return
        first, last = (self.run_time_of(e.time_s) for e in (exits[0], exits[-1]))
        if len(exits) == 1:
            self._line(f"safety zone_exit t={first:.2f} s: {exits[0].cause}{_where(exits[0])}")
            return
        self._line(
            f"safety zone_exit x{len(exits)} t={first:.2f}-{last:.2f} s, last: "
            f"{exits[-1].cause}{_where(exits[-1])}"
        )

    def _line(self, text: str) -> None:
        self._out.write(f"{_CLEAR_LINE if self._live else ''}{text}\n")
        self._out.flush()
        self._status_shown = False

    def trained(self, report: TrainReport) -> None:
        self._line(format_training(report))

    def learner(self, state: str, why: str) -> None:
        """The learner node came up, was lost, or came back."""
        self._learner = state
        self._line(f"learner {state}: {why}")

    def close(self) -> None:
        """End the live line so what follows starts on a fresh line."""
        self._zone_exit_summary()
        if self._live and self._status_shown:
            self._out.write("\n")
            self._out.flush()
            self._status_shown = False


def _where(message: SafetyMessage) -> str:
    if message.pose is None:
        return ""
    return f" at ({message.pose.x_m:+.3f}, {message.pose.y_m:+.3f}) m"
