"""The open-loop periodic gait of Cully et al. (2015), as run on the Qutee.

A genotype is 24 numbers in [0, 1]: for each of the 4 legs, an (amplitude, phase, duty)
triple for the shoulder and one shared by the elbow and the wrist. Each triple makes a
periodic signal sampled at ``samples_per_period`` points over one period:

1. a square wave, ``+amplitude`` for the first ``duty`` fraction of the period and
   ``-amplitude`` after;
2. smoothed by circular convolution with a normalised Gaussian kernel;
3. rotated left by ``floor(samples * phase)`` samples (the phase shift).

Signals are scaled into joint angles: the shoulder by ``shoulder_amplitude_rad`` (a range
narrower than the joint's +-pi/2, so the legs cannot swing under the body and flip it), the
elbow by ``leg_amplitude_rad`` and the wrist by minus that: in the project's URDF the elbow
and wrist turn about parallel axes, so opposite angles keep the lower leg vertical and the
foot moves up and down. Between samples the target is held (zero-order hold), as on the
robot's own firmware.

Joint order everywhere: leg 1..4 (front-left, rear-left, rear-right, front-right, counter-
clockwise seen from above), and in each leg shoulder, elbow, wrist.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from rfqd_rt.config import ControllerConfig

__all__ = [
    "GENOTYPE_DIM",
    "JOINT_NAMES",
    "N_JOINTS",
    "PeriodicGaitController",
    "control_signals",
    "crouch_targets",
    "joint_target_table",
    "sample_count",
    "step_actions",
    "validate_genotypes",
]

N_LEGS = 4
JOINTS_PER_LEG = 3
N_JOINTS = N_LEGS * JOINTS_PER_LEG
GENOTYPE_DIM = 24
JOINT_NAMES: tuple[str, ...] = tuple(
    f"leg{leg}_{joint}" for leg in range(1, N_LEGS + 1) for joint in ("shoulder", "elbow", "wrist")
)

# Duty fractions such as 0.29 land a hair under an integer sample count in binary floating
# point; without this nudge floor(100 * 0.29) would be 28, not 29.
_SAMPLE_EPS = 1e-9


def sample_count(fraction: np.ndarray | float, samples: int) -> np.ndarray:
    """How many of a period's ``samples`` points a ``fraction`` of it (a duty, a phase)
    spans: ``floor(samples * fraction)``, nudged so that 0.29 of 100 is 29."""
    return np.floor(samples * np.asarray(fraction, dtype=np.float64) + _SAMPLE_EPS)


def crouch_targets(elbow_rad: float) -> np.ndarray:
    """Joint targets (rad, shape (12,)) of a crouch: every elbow at ``elbow_rad`` (negative
    raises the feet, so the body sinks), every wrist at minus that (lower legs vertical),
    shoulders at 0.

    Raises:
        ValueError: ``elbow_rad`` is not finite.
    """
    if not math.isfinite(elbow_rad):
        raise ValueError(f"crouch_targets: elbow_rad = {elbow_rad!r}: must be finite")
    return np.tile([0.0, elbow_rad, -elbow_rad], N_LEGS)


def validate_genotypes(genotypes: np.ndarray, name: str = "genotype") -> np.ndarray:
    """Return ``genotypes`` as float64 of shape (n, 24), or raise ValueError with the reason."""
    arr = np.asarray(genotypes, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != GENOTYPE_DIM:
        raise ValueError(
            f"{name}: shape {np.shape(genotypes)}: must be ({GENOTYPE_DIM},) or (n, {GENOTYPE_DIM})"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    if np.any(arr < 0.0) or np.any(arr > 1.0):
        bad = float(arr[(arr < 0.0) | (arr > 1.0)][0])
        raise ValueError(f"{name}: value {bad!r} outside [0, 1]")
    return arr


def _gaussian_kernel(half_width: int, sigma: float) -> np.ndarray:
    offsets = np.arange(-half_width, half_width + 1, dtype=np.float64)
    kernel = np.exp(-(offsets**2) / (2.0 * sigma * sigma))
    return kernel / kernel.sum()


def control_signals(
    amplitude: np.ndarray,
    phase: np.ndarray,
    duty: np.ndarray,
    *,
    samples: int,
    half_width: int,
    sigma: float,
) -> np.ndarray:
    """Smoothed, phase-shifted square waves: inputs of any shape S, output S + (samples,)."""
    amplitude, phase, duty = np.broadcast_arrays(
        np.asarray(amplitude, float), np.asarray(phase, float), np.asarray(duty, float)
    )
    index = np.arange(samples)
    up_samples = sample_count(duty, samples)[..., None]
    square = np.where(index < up_samples, amplitude[..., None], -amplitude[..., None])
    kernel = _gaussian_kernel(half_width, sigma)
    smooth = np.zeros_like(square)
    for offset, weight in zip(range(-half_width, half_width + 1), kernel, strict=True):
        smooth += weight * np.roll(square, -offset, axis=-1)
    start = sample_count(phase, samples).astype(np.int64)[..., None]
    return np.take_along_axis(smooth, (index + start) % samples, axis=-1)


def joint_target_table(genotypes: np.ndarray, config: ControllerConfig) -> np.ndarray:
    """Joint targets (rad) over one period: shape (n, samples, 12) for genotypes (n, 24)."""
    g = validate_genotypes(genotypes).reshape(-1, N_LEGS, 2, 3)  # leg, (shoulder, leg), triple
    signals = control_signals(
        g[..., 0],
        g[..., 1],
        g[..., 2],
        samples=config.samples_per_period,
        half_width=config.smoothing_half_width,
        sigma=config.smoothing_sigma,
    )  # (n, leg, 2, samples)
    shoulder = config.shoulder_amplitude_rad * signals[:, :, 0]
    elbow = config.leg_amplitude_rad * signals[:, :, 1]
    wrist = -elbow
    table = np.stack([shoulder, elbow, wrist], axis=2)  # (n, leg, joint, samples)
    return table.reshape(g.shape[0], N_JOINTS, -1).transpose(0, 2, 1).copy()


def sample_index(t_s: float | np.ndarray, config: ControllerConfig) -> np.ndarray | int:
    """Index into the period table of time ``t_s`` since the controller started."""
    phase = np.floor(np.asarray(t_s) / config.period_s * config.samples_per_period + _SAMPLE_EPS)
    index = phase.astype(np.int64) % config.samples_per_period
    return int(index) if index.ndim == 0 else index


def step_actions(
    genotypes: np.ndarray,
    config: ControllerConfig,
    *,
    control_hz: float,
    step_hz: float,
    steps: int,
) -> np.ndarray:
    """What the model sees of the controller at each of its steps: (n, steps, 24).

    Model step ``k`` covers the control ticks ``k*r .. (k+1)*r - 1`` (``r = control_hz /
    step_hz``, an integer); its action is the 12 targets of its first tick followed by the
    mean of the 12 targets over its ticks. Computed from the genotype, so training data and
    imagined rollouts see the same numbers.
    """
    ratio = control_hz / step_hz
    r = round(ratio)
    if r < 1 or abs(ratio - r) > 1e-9:
        raise ValueError(
            f"control_hz / step_hz = {ratio!r}: must be a whole number (control ticks per step)"
        )
    table = joint_target_table(genotypes, config)  # (n, samples, 12)
    ticks = np.arange(steps * r) / control_hz
    targets = table[:, sample_index(ticks, config)]  # (n, steps * r, 12)
    targets = targets.reshape(table.shape[0], steps, r, N_JOINTS)
    return np.concatenate([targets[:, :, 0], targets.mean(axis=2)], axis=-1)


def _joint_angles(positions_rad: np.ndarray) -> np.ndarray:
    """A read-only copy of 12 finite joint angles (rad); ValueError naming the problem."""
    start = np.array(positions_rad, dtype=np.float64)
    if start.shape != (N_JOINTS,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start_rad: shape {start.shape}, need ({N_JOINTS},) finite joint angles")
    start.setflags(write=False)
    return start


class PeriodicGaitController:
    """One genotype turned into a function of time: ``targets_at(t_s)`` -> 12 angles (rad).

    Started from given joint angles (:meth:`starting_from`), the targets blend linearly
    from those angles into the gait's over ``config.ramp_s``: at 0 s the target is where
    the joints are, from ``ramp_s`` on the gait's own (``ramp_s = 0``, the default: they
    jump to the gait's at once). Why it exists: jumping swings every servo at full speed
    at once; from standing, 27 of a 2-hour repertoire's 210 controllers tipped the robot
    within 0.12 s that way (seed 1, ``bench/diagnostics/damage_survey.py``, 2026-12-20), none over a
    0.3 s ramp. Why it is off: a repertoire learned with the ramp (seed 4, 250
    evaluations) was stopped for tipping 122 times in 15 maze trials, against 12 for one
    learned jumping (README, the watchdog). The model's actions (:func:`step_actions`) stay
    the gait's own: every execution ramps the same way from the joint angles of its start
    state, which the model sees.
    """

    def __init__(
        self, genotype: np.ndarray, config: ControllerConfig, *, start_rad: np.ndarray | None = None
    ) -> None:
        self.genotype = validate_genotypes(genotype)[0].copy()
        self.genotype.setflags(write=False)
        self.config = config
        self.table = joint_target_table(self.genotype, config)[0]
        self.table.setflags(write=False)
        self.start_rad = None if start_rad is None else _joint_angles(start_rad)

    def starting_from(self, positions_rad: np.ndarray) -> PeriodicGaitController:
        """This controller, ramped in from the joint angles ``positions_rad`` (12,) (rad):
        where the joints are when its execution starts. It shares this one's target table
        (nothing is recomputed on the control loop's first tick)."""
        start = _joint_angles(positions_rad)
        if self.config.ramp_s <= 0.0:
            return self  # no ramp: the gait's own targets from 0 s
        ramped = copy.copy(self)
        ramped.start_rad = start
        return ramped

    def targets_at(self, t_s: float) -> np.ndarray:
        """Joint targets (rad, shape (12,)) at ``t_s`` seconds after the controller started."""
        if not math.isfinite(t_s) or t_s < 0.0:
            raise ValueError(f"targets_at: t_s = {t_s!r}: must be finite and >= 0")
        target = self.table[sample_index(t_s, self.config)].copy()
        ramp_s = self.config.ramp_s
        if self.start_rad is not None and t_s < ramp_s:
            return self.start_rad + (t_s / ramp_s) * (target - self.start_rad)
        return target
