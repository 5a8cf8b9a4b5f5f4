"""The safety watchdog's judgement: what a filtered state (or its absence) calls for.

:class:`Watchdog` is pure: the session feeds it every ``/state`` message and, at the
control rate, the time of the last usable mocap frame; it answers with a
:class:`SafetyVerdict`. The session acts on it: a *preemption* aborts the running
controller and lets the algorithm choose recovery; a *stop* aborts it, stands the robot and
halts learning (until an operator resumes, or for good in simulation).

The rules, in order:

0. a state the estimator predicted more than ``watchdog.max_coast_s`` past its last
   accepted frame is not acted on (*hold back*: the session says so): a fall or a zone exit
   must be the robot's, not the filter's, and rule 4 stops the robot if no frame is
   accepted for long; a tracking jump (the estimator restarted with the body's pose moved
   farther than ``estimator.jump_m``) stops: where the robot is is not known;
1. a fall (tilt past ``robot.fall_tilt_rad``) stops; a body *tipping* (for some tier of
   ``watchdog.tip_tiers``, tilt above its tilt and, at its current rate, past the fall
   limit within its horizon) preempts an exploring controller, the robot stands, and
   that controller is never proposed again: a fall avoided rather than recorded (a
   recovery controller is an elite that was once executed whole: it is left to rule 1,
   and with a model recovery passes over the elites predicted to tip the robot from its
   state, ``recovery.avoid_tipping``);
2. leaving the recovery zone stops;
3. leaving the exploration zone while exploring preempts (once per controller), when the
   variant has a recovery policy and ``watchdog.preempt_on_exploration_exit`` is on;
4. no usable mocap frame for ``watchdog.mocap_stale_s`` stops: the pose is unknown.

A driver fault (:class:`drivers.interface.DriverError`, raised by the driver itself) stops
the robot too; the session handles it where the driver is called.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rfqd_rt.config import ExperimentConfig

__all__ = ["SafetyAction", "SafetyCause", "SafetyVerdict", "Watchdog"]


class SafetyAction(enum.Enum):
    NONE = "none"
    HOLD_BACK = "hold back"  # nothing done, on purpose: the state is not to be trusted
    PREEMPT = "preempt"
    STOP = "stop"


class SafetyCause(enum.Enum):
    """Why the watchdog (or the driver) acted; ``cause`` text says it for people."""

    NONE = "none"
    FALL = "fall"
    LEFT_RECOVERY_ZONE = "left the recovery zone"
    LEFT_EXPLORATION_ZONE = "left the exploration zone"
    MOCAP_STALE = "mocap stale"
    TRACKING_JUMP = "tracking jump"
    TIPPING = "tipping"
    COASTING = "estimate coasting"
    DRIVER_FAULT = "driver fault"


@dataclass(frozen=True, slots=True)
class SafetyVerdict:
    action: SafetyAction
    cause: SafetyCause = SafetyCause.NONE  # why, as a value to act on
    detail: str = ""  # why, in words (what /safety says)


_FINE = SafetyVerdict(SafetyAction.NONE)


class Watchdog:
    """Judges states against the zones, the fall limit and mocap freshness."""

    def __init__(
        self,
        *,
        exploration_radius_m: float,
        recovery_radius_m: float,
        fall_tilt_rad: float,
        mocap_stale_s: float,
        preempt_on_exploration_exit: bool,
        max_coast_s: float = 0.05,
        tip_tiers: Sequence[tuple[float, float]] = ((0.5, 0.4), (0.35, 0.1)),
    ) -> None:
        if not 0.0 < exploration_radius_m < recovery_radius_m:
            raise ValueError(
                f"radii {exploration_radius_m!r}, {recovery_radius_m!r}: need "
                "0 < exploration_radius_m < recovery_radius_m"
            )
        self.exploration_radius_m = exploration_radius_m
        self.recovery_radius_m = recovery_radius_m
        self.fall_tilt_rad = fall_tilt_rad
        self.mocap_stale_s = mocap_stale_s
        self.preempt_on_exploration_exit = preempt_on_exploration_exit
        self.max_coast_s = max_coast_s
        # (tilt above, horizon) per tier: docs/decisions/tip-tiers.md
        self._tip_tiers = tuple((float(tilt), float(horizon)) for tilt, horizon in tip_tiers)

    @classmethod
    def from_config(
        cls, config: ExperimentConfig, *, preempt_on_exploration_exit: bool
    ) -> Watchdog:
        """The watchdog of ``config``'s zones, fall limit, mocap freshness and tipping rule;
        whether an exploration exit preempts is the caller's (it depends on the variant)."""
        w = config.watchdog
        return cls(
            exploration_radius_m=config.zones.exploration_radius_m,
            recovery_radius_m=config.zones.recovery_radius_m,
            fall_tilt_rad=config.robot.fall_tilt_rad,
            mocap_stale_s=w.mocap_stale_s,
            preempt_on_exploration_exit=preempt_on_exploration_exit,
            max_coast_s=w.max_coast_s,
            tip_tiers=w.tip_tiers,
        )

    @classmethod
    def tilt_rules(cls, config: ExperimentConfig) -> Watchdog:
        """The watchdog of ``config`` for a robot judged on its tilt alone (a fall, tipping):
        judged with ``distance_from_centre_m=0`` (a maze, an open floor), it never acts on
        the zones; an exploration exit never preempts."""
        return cls.from_config(config, preempt_on_exploration_exit=False)

    def tipping_horizon_s(self, tilt_rad: float, tilt_rate_rad_s: float) -> float | None:
        """The horizon (s) of the first tier that calls this tilt (rad) at this rate (rad/s)
        tipping: above the tier's tilt and, at its rate, past the fall limit within its
        horizon; ``None`` if none does (a tier with horizon 0 is off)."""
        rising_rad_s = max(0.0, tilt_rate_rad_s)
        for min_tilt_rad, horizon_s in self._tip_tiers:
            reach_rad = tilt_rad + rising_rad_s * horizon_s
            if horizon_s > 0.0 and tilt_rad > min_tilt_rad and reach_rad > self.fall_tilt_rad:
                return horizon_s
        return None

    def judge_state(
        self,
        *,
        distance_from_centre_m: float,
        tilt_rad: float,
        exploring: bool,
        jump_m: float = 0.0,
        coasting_s: float = 0.0,
        tilt_rate_rad_s: float = 0.0,
    ) -> SafetyVerdict:
        """The verdict on one filtered state (rules 0-3); ``jump_m`` is how far the
        estimator's pose jumped at a restart (0: none), ``coasting_s`` how long it predicted
        alone, ``tilt_rate_rad_s`` how fast its tilt grows."""
        if jump_m > 0.0:
            return SafetyVerdict(
                SafetyAction.STOP,
                SafetyCause.TRACKING_JUMP,
                f"motion capture: the body's tracked pose jumped {jump_m:.2f} m (a lost or "
                "swapped body): where the robot is is not known",
            )
        if coasting_s > self.max_coast_s:
            return SafetyVerdict(
                SafetyAction.HOLD_BACK,
                SafetyCause.COASTING,
                f"estimate predicted {coasting_s:.2f} s past its last accepted frame "
                f"(> {self.max_coast_s} s): tilt {tilt_rad:.2f} rad, "
                f"{distance_from_centre_m:.2f} m from the centre not acted on",
            )
        if tilt_rad > self.fall_tilt_rad:
            return SafetyVerdict(
                SafetyAction.STOP,
                SafetyCause.FALL,
                f"fall: tilt {tilt_rad:.2f} rad > {self.fall_tilt_rad} rad",
            )
        horizon_s = self.tipping_horizon_s(tilt_rad, tilt_rate_rad_s) if exploring else None
        if horizon_s is not None:
            return SafetyVerdict(
                SafetyAction.PREEMPT,
                SafetyCause.TIPPING,
                f"tipping: tilt {tilt_rad:.2f} rad rising {tilt_rate_rad_s:.1f} rad/s, past "
                f"{self.fall_tilt_rad} rad within {horizon_s} s",
            )
        if distance_from_centre_m > self.recovery_radius_m:
            return SafetyVerdict(
                SafetyAction.STOP,
                SafetyCause.LEFT_RECOVERY_ZONE,
                f"left the recovery zone: {distance_from_centre_m:.2f} m > "
                f"{self.recovery_radius_m} m",
            )
        if (
            exploring
            and self.preempt_on_exploration_exit
            and distance_from_centre_m > self.exploration_radius_m
        ):
            return SafetyVerdict(
                SafetyAction.PREEMPT,
                SafetyCause.LEFT_EXPLORATION_ZONE,
                f"left the exploration zone: {distance_from_centre_m:.2f} m > "
                f"{self.exploration_radius_m} m",
            )
        return _FINE

    def judge_freshness(
        self, *, now_s: float, last_frame_s: float, last_rejection: str = ""
    ) -> SafetyVerdict:
        """The verdict on mocap freshness (rule 4); ``last_rejection``: what the estimator
        last said of a frame it did not accept (e.g. ``frozen``), for the cause text."""
        age = now_s - last_frame_s
        if age > self.mocap_stale_s:
            why = {
                "frozen": " (the tracker repeats the same frame)",
                "outlier": " (every frame rejected as an outlier)",
                "invalid": " (the body is not tracked)",
            }.get(last_rejection, "")
            return SafetyVerdict(
                SafetyAction.STOP,
                SafetyCause.MOCAP_STALE,
                f"mocap stale: no usable frame for {age:.2f} s > {self.mocap_stale_s} s{why}",
            )
        return _FINE
