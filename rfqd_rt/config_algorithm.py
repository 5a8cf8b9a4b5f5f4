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
        "an execution blends the joints from where they are into the controller's targets over "
        "this long (s; 0: it jumps to them, as the paper's; 0.3 measured: no tip at a start, "
        "but a repertoire learned so tipped the robot 10x as often in the mazes)",
        ge=0,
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

    members: int = key(4, "ensemble members", ge=1)
    hidden_layers: int = key(2, "hidden layers per member", ge=1)
    hidden_units: int = key(500, "units per hidden layer", ge=1)
    retrain_every: int = key(10, "retrain after this many new real evaluations", ge=1)
    step_hz: float = key(10.0, "model steps per second (a divisor of robot.control_hz)", gt=0)
    learning_rate: float = key(
        3e-3, "Adam learning rate (1e-3 in mbrl-lib; 3e-3 measured better here)", gt=0
    )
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
        "also train on every transition's left-right mirror image (rfqd_rt.symmetry; the "
        "Qutee is symmetric about its x-z plane): twice the data, twice the training compute",
    )
    turn_augment: bool = key(
        False,
        "also train on every transition's quarter-turn images (rfqd_rt.symmetry; the body is "
        "square, its legs a quarter turn apart): with mirror_augment all 8 of the square's "
        "symmetries, 8 times the data and the training compute (4 without it)",
    )
    images_per_epoch: int = key(
        0,
        "each epoch every member trains on this many images' worth of its rows, drawn afresh "
        "from all of them (0: all; 2 with turn_augment: the mirror images' compute, all 8 "
        "images seen over the epochs)",
        ge=0,
    )
    buffer_capacity: int = key(
        200_000, "transitions kept in the replay buffer (oldest dropped first)", ge=1
    )
    device: str = key("cpu", "torch device of the model (cpu, cuda, cuda:1, ...)")
    threads: int = key(
        0, "torch threads for training and rollouts (0: one in the learner node, which keeps the "
        "arithmetic deterministic and the other core for the robot's loop; torch's default for "
        "a model used in-process)", ge=0,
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
        1.0, "novelty is discounted by this times the model disagreement (m per m)", ge=0
    )
    tip_margin_rad: float = key(
        0.4,
        "an imagined controller whose predicted tilt comes within this of robot.fall_tilt_rad "
        "never becomes a candidate, nor a shortlisted one re-predicted from the robot's state "
        "(rad; as large as robot.fall_tilt_rad: no candidate at all)",
        ge=0,
    )
    tip_ban_radius: float = key(
        0.2,
        "no controller within this genotype distance (Euclidean, genes in [0, 1]) of one the "
        "watchdog stopped for tipping the robot is offered again (0: only that one; 0.2: 76 % "
        "of the picks that near an earlier tipper tipped too, 24 % of the others; "
        "bench/tip_rule.py --neighbours)",
        ge=0,
        le=5,
    )
    tip_risk_share: float = key(
        0.0,
        "no candidate is offered whose imagination.tip_risk_neighbours nearest executed "
        "controllers hold this share of tippers or more (0: off; 0.5 over the 2-hour cells' "
        "picks: those withheld tipped 49-70 %, all picks 6-28 %)",
        ge=0,
        le=1,
    )
    tip_risk_neighbours: int = key(
        10, "how many nearest executed controllers imagination.tip_risk_share counts", ge=1
    )
    calibration_window: int = key(
        30,
        "the model's expected error of a pick is its disagreement times the median error / "
        "disagreement of the last this many executed picks (rfqd_rt/calibration.py; reported "
        "on /episode as disagreement_scale, the BSP's ranking unchanged; 0: off, scale 1)",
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
        "with a model: before choosing a recovery controller, ask it which elites would tip "
        "the robot from its state (a predicted tilt within imagination.tip_margin_rad of "
        "robot.fall_tilt_rad) and pass those over (false: choose by displacement alone)",
    )
    symmetric_images: bool = key(
        True,
        "without a model, when no elite brings the robot nearer the centre, run the image of "
        "one that does (its mirror image or a quarter turn of it: the square robot's "
        "symmetries; in simulation it walks as predicted within a median 1.2 cm, at most 2.2) "
        "before a new controller (false: a new controller at once, as before 2026-12-23; on a "
        "robot whose legs are not alike, false)",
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
    learn_from_collisions: bool = key(
        True,
        "also update the GP with the outcome of an action that touched a wall (false: such an "
        "outcome is the wall's, not the controller's, and is not learned)",
    )
    censor_collisions: bool = key(
        True,
        "learn an action that touched a wall (learn_from_collisions) as censored: along each "
        "touched wall's normal the controller is taken to go as far as predicted where the "
        "wall explains the shortfall; along the wall, and away from it, as observed (false: "
        "as observed; true since 2026-12-20: seed 1's 2-hour repertoire 5/5 on each maze, "
        "zigzag median 17 actions against 3/5 and 68)",
    )
    blocked_radius_m: float = key(
        0.1,
        "with censor_collisions, a blocked action's measured outcome still predicts its "
        "controller (and its neighbours) when the robot is within this of where it started and "
        "turned within 0.5 rad of its heading then: the wall is still in the way (m; 0: never)",
        ge=0,
    )
    move_check: Literal["line", "path"] = key(
        "line",
        "what is checked against the walls for a move: line, the straight line to the "
        "predicted end; path, the controller's body path as its run recorded it (its last "
        "completed execution), and once executed in the trial as measured there, brought to "
        "the predicted end (a controller without one: the line)",
    )
    max_recorded_tilt_rad: float = key(
        0.0,
        "leave out the controllers whose largest tilt in their run's recorded completed "
        "executions passed this: they came near tipping the robot there (rad; 0: keep "
        "all; a controller never recorded is kept, and if none is left all are)",
        ge=0,
    )
    clearance_m: float = key(
        0.0,
        "prefer the best controller whose move to its predicted end (as move_check says) stays "
        "this far from every wall, and take one that only keeps collision_radius_m if none "
        "does (m; 0: no preference; 0.18 measured better for an intact robot, worse with a "
        "damaged leg)",
        ge=0,
    )
    collision_noise_var: float = key(
        0.0,
        "GP observation noise variance of an action that touched a wall (learn_from_collisions"
        "): larger than gp_noise_var, a blocked outcome moves the predictions less (0: "
        "gp_noise_var; 0.01 measured better for an intact robot, worse with a damaged leg)",
        ge=0,
    )
    uncertainty_weight: float = key(
        0.0,
        "pick the controller minimising sqrt(d^2 + this x the GP's end-point variance), d its "
        "predicted distance to the waypoint (0: the mean alone, as the RTE paper; 1 measured "
        "worse)",
        ge=0,
    )
    gp_length_scale_m: float = key(0.1, "GP kernel length scale in descriptor space (m)", gt=0)
    gp_signal_var_m2: float = key(0.01, "GP prior variance of the displacement outputs (m^2)", gt=0)
    gp_heading_signal_var: float = key(0.1, "GP prior variance of the heading outputs", gt=0)
    gp_noise_var: float = key(0.001, "GP observation noise variance", gt=0)
    prior_map_ridge: float = key(
        0.05,
        "turn, scale and shift every recorded displacement by the similarity fitted to the "
        "observed ones (ridge towards the identity with this weight, m^2), and let the GP "
        "correct that prior instead once the records miss by 3x what the GP expects and it "
        "misses by less, so a damaged leg is learned by every controller at once (0: off, "
        "the RTE paper's fixed prior; "
        "0.05 measured: see the README's rfqd-rt navigate)",
        ge=0,
    )
