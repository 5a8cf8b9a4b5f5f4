"""The algorithm's configuration: the controller, the zones, the archive and QD, the model,
imagination and recovery, and navigation with a repertoire (the paper's parameters)."""

from __future__ import annotations

import dataclasses
import re
from typing import Literal

from rfqd_rt.config_schema import ConfigError, key

__all__ = [
    "ArchiveConfig",
    "ControllerConfig",
    "ImaginationConfig",
    "ModelConfig",
    "NavigationConfig",
    "QDConfig",
    "RecoveryConfig",
    "VariationConfig",
    "ZonesConfig",
]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    """The open-loop periodic gait of Cully et al. 2015, as on the Qutee."""

    period_s: float = key(1.0, "period of the gait (s)", gt=0)
    samples_per_period: int = key(100, "points sampled over one period", ge=4)
    smoothing_half_width: int = key(
        10, "half width of the Gaussian smoothing kernel (samples)", ge=0
    )
    smoothing_sigma: float = key(3.0, "standard deviation of the smoothing kernel (samples)", gt=0)
    shoulder_amplitude_rad: float = key(
        0.5,
        "largest shoulder swing (rad); kept well inside +-pi/2 so the robot cannot flip",
        gt=0,
        le=1.5708,
    )
    # +-pi/4 (the joint limit) let evolved extreme postures flip the robot every time.
    leg_amplitude_rad: float = key(
        0.6, "largest elbow and wrist angle (rad); the joints allow +-pi/4", gt=0, le=0.7854
    )
    execution_s: float = key(5.0, "duration of one execution of a controller (s)", gt=0)
    ramp_s: float = key(
        0.0,
        "blend the joints into a controller's targets over this long (s; 0: jump, as the paper)",
        ge=0,
        decision="controller-ramp",
    )

    def __post_init__(self) -> None:
        if 2 * self.smoothing_half_width + 1 > self.samples_per_period:
            raise ConfigError(
                f"config: controller.smoothing_half_width = {self.smoothing_half_width}: "
                f"must be at most {(self.samples_per_period - 1) // 2} "
                f"(the kernel must fit in samples_per_period)"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ZonesConfig:
    """Safety zones around the start position."""

    exploration_radius_m: float = key(0.5, "radius of the exploration disc (m)", gt=0)
    recovery_radius_m: float = key(0.75, "outer radius of the recovery ring (m)", gt=0)
    beta_m: float = key(0.3, "safety buffer of the exploration parameter (m)", ge=0)

    def __post_init__(self) -> None:
        if self.recovery_radius_m <= self.exploration_radius_m:
            raise ConfigError(
                f"config: zones.recovery_radius_m = {self.recovery_radius_m}: must be > "
                f"zones.exploration_radius_m ({self.exploration_radius_m})"
            )
        if self.beta_m >= self.exploration_radius_m:
            raise ConfigError(
                f"config: zones.beta_m = {self.beta_m}: must be < "
                f"zones.exploration_radius_m ({self.exploration_radius_m})"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ArchiveConfig:
    """Unstructured archive (Cully & Demiris 2018)."""

    l_m: float = key(0.045, "distance threshold between elites in descriptor space (m)", gt=0)
    k: int = key(15, "neighbours averaged for novelty", ge=1)
    eps: float = key(0.1, "exclusive epsilon-dominance margin", ge=0, lt=1)
    coverage_range_m: float = key(
        0.5, "coverage grid spans [-range, range] on each descriptor axis (m)", gt=0
    )
    coverage_cells: int = key(20, "coverage grid cells per descriptor axis", ge=1)


@dataclasses.dataclass(frozen=True, kw_only=True)
class VariationConfig:
    """Iso+LineDD (Vassiliades & Mouret 2018)."""

    sigma_iso: float = key(0.01, "isotropic Gaussian mutation strength", ge=0)
    sigma_line: float = key(0.2, "spread along the line between the two parents", ge=0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class QDConfig:
    """Quality-diversity loop."""

    initial_random: int = key(10, "random controllers executed before variation starts", ge=1)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """Probabilistic ensemble dynamics model."""

    members: int = key(4, "ensemble members", ge=1, decision="ensemble-size")
    hidden_layers: int = key(2, "hidden layers per member", ge=1)
    hidden_units: int = key(500, "units per hidden layer", ge=1)
    retrain_every: int = key(10, "retrain after this many new real evaluations", ge=1)
    step_hz: float = key(10.0, "model steps per second (a divisor of robot.control_hz)", gt=0)
    learning_rate: float = key(3e-3, "Adam learning rate (mbrl-lib uses 1e-3)", gt=0)
    weight_decay: float = key(5e-5, "Adam weight decay", ge=0)
    batch_size: int = key(256, "transitions per member per training step", ge=1)
    max_epochs: int = key(50, "most epochs of one retraining", ge=1)
    patience: int = key(5, "epochs without holdout improvement before stopping", ge=1)
    holdout_fraction: float = key(
        0.1, "share of the transitions kept out for early stopping", gt=0, lt=1
    )
    max_holdout: int = key(5000, "most transitions in the holdout set", ge=1)
    mirror_augment: bool = key(
        True,
        "also train on every transition's left-right mirror image (twice the data and compute)",
        decision="mirror-images",
    )
    turn_augment: bool = key(
        False,
        "also train on the quarter-turn images (with the mirror: 8 images, 8x the compute)",
        decision="quarter-turn-images",
    )
    images_per_epoch: int = key(
        0,
        "images' worth of its rows each member trains on per epoch, drawn afresh (0: all)",
        ge=0,
        decision="quarter-turn-images",
    )
    buffer_capacity: int = key(
        200_000, "transitions kept in the replay buffer (oldest dropped first)", ge=1
    )
    device: str = key("cpu", "torch device of the model (cpu, cuda, cuda:1, ...)")
    threads: int = key(
        0, "torch threads for training and rollouts (0: one in the learner node)", ge=0,
    )  # fmt: skip

    def __post_init__(self) -> None:
        if not re.fullmatch(r"cpu|cuda(:\d+)?|mps", self.device):
            raise ConfigError(
                f"config: model.device = {self.device!r}: must be cpu, cuda, cuda:N or mps"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ImaginationConfig:
    """QD in imagination and the behaviour selection policy."""

    batch_size: int = key(256, "imagined offspring per batch (one batched rollout)", ge=1)
    batches_per_evaluation: int = key(
        4, "most imagined batches per real evaluation (while it walks, or stands: sequential)", ge=0
    )
    priority: Literal["novelty", "safety", "disagreement"] = key(
        "novelty", "how the BSP ranks safe candidates: novelty, safety or disagreement"
    )
    shortlist: int = key(
        64, "best candidates re-predicted from the robot's current state (0: none)", ge=0
    )
    disagreement_penalty: float = key(
        1.0,
        "novelty is discounted by this times the model disagreement (m per m)",
        ge=0,
        decision="disagreement-penalty",
    )
    tip_margin_rad: float = key(
        0.4,
        "no candidate whose predicted tilt comes within this of robot.fall_tilt_rad (rad)",
        ge=0,
    )
    tip_ban_radius: float = key(
        0.2,
        "nothing this near (genotype distance) a controller stopped for tipping is offered again",
        ge=0,
        le=5,
        decision="tip-ban",
    )
    tip_risk_share: float = key(
        0.0,
        "withhold a candidate whose nearest executed controllers hold this share of tippers",
        ge=0,
        le=1,
        decision="tip-risk",
    )
    tip_risk_neighbours: int = key(
        10, "how many nearest executed controllers imagination.tip_risk_share counts", ge=1
    )
    calibration_window: int = key(
        30,
        "a pick's expected error: its disagreement x the median ratio of this many picks (0: off)",
        ge=0,
        le=100000,
    )
    calibration_min_picks: int = key(
        10, "executed picks before the calibration's scale departs from 1", ge=1
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class RecoveryConfig:
    """Recovery policy and controller update."""

    alpha: float = key(0.8, "weight of a new measurement in the controller update", ge=0, le=1)
    avoid_tipping: bool = key(
        True,
        "with a model, pass over the elites predicted to tip the robot from its state",
        decision="recovery-tip-check",
    )
    symmetric_images: bool = key(
        True,
        "when no elite homes and there is no model, try an elite's image before a new controller",
        decision="recovery-images",
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class NavigationConfig:
    """rfqd-rt navigate: A* through a maze and Reset-free Trial-and-Error with a repertoire."""

    robot_radius_m: float = key(0.18, "walls are grown by this much for planning (m)", ge=0)
    collision_radius_m: float = key(
        0.12, "a move may not bring the robot's centre this close to a wall (m)", ge=0
    )
    grid_resolution_m: float = key(0.02, "occupancy grid cell size (m)", gt=0)
    waypoint_distance_m: float = key(0.3, "aim this far along the A* path (m)", gt=0)
    goal_tolerance_m: float = key(0.05, "the goal is reached within this distance (m)", gt=0)
    max_actions: int = key(100, "a trial fails after this many actions", ge=1)
    stop_on_collision: bool = key(False, "end a trial (failed) at its first touch of a wall")
    learning: bool = key(True, "update the repertoire's GP with each action's outcome (RTE)")
    collision_learning: Literal["censored", "observed", "ignored"] = key(
        "censored",
        "an action that touched a wall is learned censored (by the wall), as observed, or not",
        decision="collision-learning",
    )
    blocked_radius_m: float = key(
        0.1,
        "censored: a blocked outcome still predicts its controller this near its start (m)",
        ge=0,
        decision="collision-learning",
    )
    move_check: Literal["line", "path"] = key(
        "line",
        "checked against the walls: line (straight to the predicted end) or path (as recorded)",
        decision="move-check",
    )
    max_recorded_tilt_rad: float = key(
        0.0,
        "leave out controllers whose recorded executions tilted past this (rad; 0: keep all)",
        ge=0,
        decision="recorded-tilt",
    )
    clearance_m: float = key(
        0.0,
        "prefer moves that stay this far from every wall (m; 0: no preference)",
        ge=0,
        decision="collision-rules",
    )
    collision_noise_var: float = key(
        0.0,
        "GP noise variance of a learned action that touched a wall (0: gp_noise_var)",
        ge=0,
        decision="collision-rules",
    )
    uncertainty_weight: float = key(
        0.0,
        "pick by sqrt(d^2 + this x the GP's end-point variance) (0: the mean alone, as RTE)",
        ge=0,
        decision="uncertainty-weight",
    )
    gp_length_scale_m: float = key(0.1, "GP kernel length scale in descriptor space (m)", gt=0)
    gp_signal_var_m2: float = key(0.01, "GP prior variance of the displacement outputs (m^2)", gt=0)
    gp_heading_signal_var: float = key(0.1, "GP prior variance of the heading outputs", gt=0)
    gp_noise_var: float = key(0.001, "GP observation noise variance", gt=0)
    prior_map_ridge: float = key(
        0.05,
        "ridge weight of the similarity fitted from recorded to observed moves (m^2; 0: off)",
        ge=0,
        decision="mapped-prior",
    )
