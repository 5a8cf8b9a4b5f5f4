"""What an execution was and what a session came to: :class:`EpisodeReport` (one
execution, measured and judged), its bus messages (:func:`episode_messages`,
:func:`elites_message`), :class:`SessionSummary` and the :class:`StopReason` a run ends for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfqd_rt import messages as msg
from rfqd_rt.algorithm import Plan, TellReport
from rfqd_rt.archive import AddResult, ArchiveMetrics, UnstructuredArchive
from rfqd_rt.messages import pose_message
from rfqd_rt.pose import Pose2D
from rfqd_rt.recovery import Mode
from scheduler.execution import ExecutionTrace
from scheduler.watchdog import SafetyCause

__all__ = [
    "STOP_REASON_OF_CAUSE",
    "EpisodeReport",
    "SessionSummary",
    "StopReason",
    "elites_message",
    "episode_messages",
]


class StopReason:
    EVALUATIONS = "evaluation budget reached"
    DURATION = "time budget reached"
    FALL = "the robot fell"
    LEFT_RECOVERY_ZONE = "the robot left the recovery zone"
    MOCAP_STALE = "motion capture went stale"
    TRACKING_JUMP = "the motion capture's tracking jumped"
    DRIVER_FAULT = "the robot's driver failed"
    OPERATOR = "stopped by the operator"
    REQUESTED = "stop requested"
    FAILURE = "the run could not record itself"


STOP_REASON_OF_CAUSE = {
    SafetyCause.FALL: StopReason.FALL,
    SafetyCause.LEFT_RECOVERY_ZONE: StopReason.LEFT_RECOVERY_ZONE,
    SafetyCause.MOCAP_STALE: StopReason.MOCAP_STALE,
    SafetyCause.TRACKING_JUMP: StopReason.TRACKING_JUMP,
    SafetyCause.DRIVER_FAULT: StopReason.DRIVER_FAULT,
}


@dataclass(frozen=True, slots=True)
class EpisodeReport:
    """One execution: plan, poses in the run frame, measurements and the archive's verdict
    (``told`` is None for a preempted execution, which the archive does not judge)."""

    index: int
    plan: Plan
    start: Pose2D
    end: Pose2D
    descriptor: np.ndarray
    fitness: float
    trace: ExecutionTrace
    told: TellReport | None
    metrics: ArchiveMetrics
    model_version: int
    preempt_latency_s: float | None = None  # first outside state -> controller stopped
    # Real evaluations so far, this one included if it completed (what run.evaluations
    # counts; preempted executions are not evaluations). None: not known, count executions.
    evaluations: int | None = None

    @property
    def genotype(self) -> np.ndarray:
        return self.plan.genotype

    @property
    def completed(self) -> bool:
        return self.trace.completed

    @property
    def verdict(self) -> AddResult | None:
        return self.told.verdict if self.told is not None else None

    @property
    def mode(self) -> Mode:
        return self.plan.mode

    @property
    def distance_from_centre_m(self) -> float:
        return self.end.distance_from_origin_m()


@dataclass(frozen=True, slots=True)
class SessionSummary:
    evaluations: int  # executions judged by the archive
    preempted: int  # executions cut short (not judged)
    stop_reason: str
    simulated_s: float
    final_pose: Pose2D
    metrics: ArchiveMetrics
    mode_counts: dict[Mode, int]
    imagined_evaluations: int
    model_version: int
    safety_events: int
    dropped_messages: int
    failure: str | None = None  # set when the run ended because it could not record itself


def episode_messages(
    report: EpisodeReport, evaluations: int
) -> tuple[msg.EpisodeMessage, msg.ArchiveMessage]:
    """``/episode`` of ``report`` and ``/archive`` after it (``evaluations`` judged so far)."""
    plan, trace, m = report.plan, report.trace, report.metrics
    verdict = report.verdict
    return (
        msg.EpisodeMessage(
            index=report.index, mode=plan.mode.value, reason=plan.reason,  # type: ignore[arg-type]
            outcome="completed" if trace.completed else "preempted",
            genotype=plan.genotype.tolist(), start=pose_message(report.start),
            end=pose_message(report.end), descriptor_m=tuple(report.descriptor.tolist()),
            fitness=report.fitness,
            verdict=verdict.status.value if verdict is not None else "not judged",  # type: ignore[arg-type]
            predicted_descriptor_m=(
                tuple(plan.predicted_descriptor.tolist())
                if plan.predicted_descriptor is not None else None
            ),
            disagreement_m=plan.disagreement, predicted_std_m=plan.predicted_std,
            disagreement_scale=plan.disagreement_scale,
            start_s=trace.start_s, end_s=trace.end_s,
            missed_ticks=trace.missed_ticks, max_lateness_s=trace.max_lateness_s,
            model_version=report.model_version, archive_id=plan.archive_id,
        ),
        msg.ArchiveMessage(
            evaluations=evaluations, size=m.size, coverage=m.coverage,
            qd_score=m.qd_score, max_fitness=msg.finite_or_none(m.max_fitness),
            mean_fitness=msg.finite_or_none(m.mean_fitness),
        ),
    )  # fmt: skip


def elites_message(archive: UnstructuredArchive, evaluations: int) -> msg.ElitesMessage:
    """``/archive/elites``: where each real elite is and how good."""
    return msg.ElitesMessage(
        evaluations=evaluations, ids=archive.ids.tolist(),
        descriptors_m=[tuple(d) for d in archive.descriptors.tolist()],
        fitnesses=archive.fitnesses.tolist(),
    )  # fmt: skip
