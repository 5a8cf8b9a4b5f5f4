"""``rfqd-rt navigate``: a learned repertoire walking the simulated Qutee through a maze.

Per trial, a fresh simulated world with the maze's walls as static bodies (and, with
``damage_leg``, one leg damaged as ``damage_kind`` says: ``"limp"``, its three servos without
force, or ``"locked"``, held at their stand angles), the robot at the maze's start. Then,
until the goal is within ``navigation.goal_tolerance_m``, ``navigation.max_actions``
actions have been taken, or no controller can move without crossing a wall:

1. A* on the occupancy grid inflated by ``navigation.robot_radius_m``, from the estimated
   pose to the goal; the waypoint ``navigation.waypoint_distance_m`` along the path;
2. the controller whose GP-predicted end point lands nearest the waypoint without crossing
   a wall (:func:`rfqd_rt.rte.choose_action`): along the straight line, or with
   ``navigation.move_check = "path"`` along the controller's body path, first as its run
   recorded it (:mod:`replay.controller_paths`), then as measured in the trial once it has
   moved there without touching a wall;
3. that controller executed for one execution (``controller.execution_s``); its observed
   displacement and turn, in the frame of its start pose, go into the GP (RTE; unless
   ``navigation.learning`` is off), so the repertoire corrects itself for a damaged leg or
   another floor. A touch of a wall during the action counts as a collision; the trial goes
   on (the walls are solid in the simulation) unless ``navigation.stop_on_collision``. An
   action that touched a wall is learned as ``navigation.collision_learning`` says (by
   default censored, :func:`rfqd_rt.rte.censored_outcome`), its measurement kept for picks
   from about where it started (``navigation.blocked_radius_m``).

The daemon's tilt rules hold in a trial too (:class:`scheduler.watchdog.Watchdog`, judged on
every control tick): a body *tipping* (by a tier of ``watchdog.tip_tiers``) stops the action, the
robot crouches for ``watchdog.tip_crouch_s`` and stands, and the trial goes on; that action
is not learned, and neither its controller nor any within ``imagination.tip_ban_radius`` of
its genotype is taken again in the trial (the daemon's ban). With
``navigation.max_recorded_tilt_rad`` the controllers whose recorded executions in the run
tilted the robot past it are left out from the start (:mod:`replay.controller_paths`). A
*fall* (tilt past the limit) ends the trial, failed. Why: in the mazes the robot climbs a
wall and flips over, a damaged one flips in the open, and a robot on its back still walks,
mirrored (one trial wandered 60 actions that way before trials checked).

Each trial is recorded as a run of its own under ``<run>/navigation/<id>/trial-<k>/``
(``run.mcap`` with ``/mocap``, ``/state``, ``/joints``, ``/command`` and one ``/episode``
per action; replayable with ``rfqd-rt replay``), next to ``results.csv`` and a PNG of the
maze with every trial's path.
"""

# Long module: a trial's world, its action loop and its ticks are one simulated session.

from __future__ import annotations

import asyncio
import csv
import dataclasses
import datetime
import functools
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from replay.controller_paths import (
    PATH_POINTS,
    ControllerPaths,
    path_in_start_frame,
)
from replay.run_directory import RunDirectory
from rfqd_rt import messages as msg
from rfqd_rt.config import (
    ExperimentConfig,
    apply_overrides,
    config_from_mapping,
    config_to_mapping,
)
from rfqd_rt.controller import JOINTS_PER_LEG, N_LEGS, PeriodicGaitController
from rfqd_rt.imagination import near_any
from rfqd_rt.maze import Maze
from rfqd_rt.planning import NoPathError, OccupancyGrid, astar, waypoint_along
from rfqd_rt.pose import Pose2D
from rfqd_rt.rte import (
    ActionChoice,
    RepertoireGP,
    censored_outcome,
    choose_action,
    distinct_directions,
    outcome_vector,
)
from rfqd_rt.seeding import rng_for
from rfqd_rt.task import arc_fitness
from scheduler.estimator import KalmanPoseEstimator
from scheduler.execution import execute_controller, hold_crouch
from scheduler.navigation.repertoire import Repertoire, load_repertoire
from scheduler.pose_tracking import PoseTracker
from scheduler.recorder import RunRecorder
from scheduler.runtime.bus import Bus
from scheduler.runtime.clock import LoopClock, run_simulated
from scheduler.watchdog import SafetyCause, SafetyVerdict, Watchdog

__all__ = [
    "DAMAGE_KINDS",
    "Repertoire",
    "TrialResult",
    "apply_damage",
    "load_repertoire",
    "navigate",
    "run_trial",
]


@dataclass
class TrialResult:
    trial: int
    success: bool
    actions: int
    time_s: float  # simulated time from the first action to the end
    collisions: int  # actions during which the robot touched a wall
    distance_to_goal_m: float
    stop_reason: str
    path_xy: list[tuple[float, float]] = field(default_factory=list)  # estimated, per frame
    path_time_s: list[float] = field(default_factory=list)  # when each of path_xy was
    action_ends_xy: list[tuple[float, float]] = field(default_factory=list)
    fell: bool = False  # the trial ended for a fall (robot.fall_tilt_rad)
    tip_preemptions: int = 0  # actions stopped because the body was tipping


DAMAGE_KINDS = ("limp", "locked")  # what a damaged leg's servos do (run_trial's damage_kind)


def check_damage(leg: int | None, kind: str) -> None:
    """Raise ValueError naming what is wrong with a damaged leg ``leg`` of kind ``kind``."""
    if kind not in DAMAGE_KINDS:
        raise ValueError(f"damage kind {kind!r}: must be one of {', '.join(DAMAGE_KINDS)}")
    if leg is not None:
        leg_joints(leg)


def apply_damage(world: QuteeSimulation, leg: int, kind: str) -> None:
    """Damage ``leg`` of ``world``'s robot for good: ``"limp"``, its servos without force, or
    ``"locked"``, held at their stand angles (:data:`DAMAGE_KINDS`)."""
    check_damage(leg, kind)
    if kind == "limp":
        world.disable_joints(leg_joints(leg))
    else:
        world.lock_joints(leg_joints(leg))


def leg_joints(leg: int) -> list[int]:
    """Joint indices of leg ``leg`` (1-4)."""
    if not 1 <= leg <= N_LEGS:
        raise ValueError(f"leg {leg}: must be 1-{N_LEGS}")
    return [JOINTS_PER_LEG * (leg - 1) + k for k in range(JOINTS_PER_LEG)]


def run_trial(
    config: ExperimentConfig, maze: Maze, repertoire: Repertoire, *, trial: int,
    damage_leg: int | None = None, damage_kind: str = "limp",
    record_in: RunDirectory | None = None, out: TextIO | None = None,
) -> TrialResult:  # fmt: skip
    """One trial through ``maze`` (module docstring)."""
    check_damage(damage_leg, damage_kind)
    nav = config.navigation
    grid = OccupancyGrid.from_maze(
        maze, resolution_m=nav.grid_resolution_m, inflate_m=nav.robot_radius_m
    )
    # Planning keeps the whole leg span clear; a move is refused only if it would bring
    # the robot's centre closer to a wall than collision_radius_m.
    moves = OccupancyGrid.from_maze(
        maze, resolution_m=nav.grid_resolution_m, inflate_m=nav.collision_radius_m
    )
    # Moves preferred: those that keep clearance_m from the walls (0: none preferred).
    clear = (
        OccupancyGrid.from_maze(maze, resolution_m=nav.grid_resolution_m, inflate_m=nav.clearance_m)
        if nav.clearance_m > 0
        else None
    )
    astar(grid, (maze.start.x_m, maze.start.y_m), maze.goal)  # an unreachable goal fails now
    gp = RepertoireGP(
        repertoire.descriptors, repertoire.outcomes(), length_scale_m=nav.gp_length_scale_m,
        signal_var_m2=nav.gp_signal_var_m2, heading_signal_var=nav.gp_heading_signal_var,
        noise_var=nav.gp_noise_var, prior_map_ridge=nav.prior_map_ridge,
    )  # fmt: skip
    result = TrialResult(trial, False, 0, 0.0, 0, math.inf, "")
    with QuteeSimulation(config.sim, start=maze.start, walls=maze.all_walls,
                         wall_height_m=maze.wall_height_m) as world:  # fmt: skip
        if damage_leg is not None:
            apply_damage(world, damage_leg, damage_kind)
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng_for(config.run.seed, f"navigation/{trial}"))

        async def main() -> None:
            loop = asyncio.get_running_loop()
            clock = LoopClock()
            bus = Bus(config.run.name, loop=loop)
            recorder = RunRecorder(record_in, config, bus, clock=loop.time) if record_in else None
            estimator = KalmanPoseEstimator(config.estimator, config.mocap)
            # The maze's world frame (the identity), and the distance to the goal.
            poses = PoseTracker(
                estimator, bus, clock, origin=Pose2D(0.0, 0.0, 0.0),
                distance_m=lambda pose: math.dist((pose.x_m, pose.y_m), maze.goal),
                on_pose=lambda pose: (result.path_xy.append((pose.x_m, pose.y_m)),
                                      result.path_time_s.append(clock.now_s())),
            )  # fmt: skip
            ready = poses.ready

            tracker = asyncio.create_task(poses.track(mocap), name="estimator")
            try:
                await robot.set_torque(True)
                await robot.stand()
                await asyncio.wait_for(ready.wait(), timeout=2.0)
                await _Trial(config, maze, repertoire, gp, _Grids(grid, moves, clear), robot,
                             world, estimator, clock, bus, result).run()  # fmt: skip
            finally:
                tracker.cancel()
                if recorder is not None:
                    recorder.close()
                bus.close()

        run_simulated(main, world, speed=config.run.speed)
    if out is not None:
        print(f"trial {trial}: {'reached the goal' if result.success else 'failed'} "
              f"({result.stop_reason}) after {result.actions} actions, {result.time_s:.0f} s, "
              f"{result.collisions} collisions, {result.distance_to_goal_m:.2f} m from the goal",
              file=out, flush=True)  # fmt: skip
    return result


@dataclass(frozen=True)
class _Grids:
    """The maze's occupancy grids: planning, the moves allowed, the moves preferred."""

    plan: OccupancyGrid  # walls grown by navigation.robot_radius_m
    moves: OccupancyGrid  # by navigation.collision_radius_m
    clear: OccupancyGrid | None  # by navigation.clearance_m (None: no preference)


@dataclass(frozen=True)
class _Pick:
    """An action's chosen controller and the predictions it was chosen on."""

    choice: ActionChoice
    predicted: np.ndarray  # (n, 4) outcomes, the walls met here taken into account
    own: Callable[[], np.ndarray]  # the controllers' own predictions, no wall met here
    source: str  # what chose it, for the record ("", ", mapped prior", ...)


@dataclass
class _Trial:
    """One trial's world and its state: what every action reads and updates."""

    config: ExperimentConfig
    maze: Maze
    repertoire: Repertoire
    gp: RepertoireGP
    grids: _Grids
    robot: SimulatedQutee
    world: QuteeSimulation
    estimator: KalmanPoseEstimator
    clock: LoopClock
    bus: Bus
    result: TrialResult
    started_s: float = 0.0
    blocked_starts: list[Pose2D | None] = field(default_factory=list)  # per GP observation
    paths: np.ndarray | None = None  # the moves' paths (navigation.move_check = "path")
    allowed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    judge: Callable[[float], SafetyVerdict] | None = None

    def __post_init__(self) -> None:
        nav = self.config.navigation
        self.started_s = self.clock.now_s()
        # The paths moves are checked along: the run's (none read: all unknown, checked as
        # lines), then each controller's as measured here once it has moved without a wall.
        if nav.move_check == "path":
            rep = self.repertoire
            self.paths = (
                rep.paths_m.copy()
                if rep.paths_m is not None
                else np.full((len(rep), PATH_POINTS, 2), np.nan)
            )
        # Not banned for tipping the robot: here, or near it in the run.
        self.allowed = ~self.repertoire.left_out(nav.max_recorded_tilt_rad)
        self.judge = functools.partial(
            _tilt_verdict, Watchdog.tilt_rules(self.config), self.estimator
        )

    def pose_now(self) -> Pose2D:
        return self.estimator.estimate(self.clock.now_s()).pose2d()

    async def run(self) -> None:
        """Action after action until the trial ends (``result.stop_reason`` says why)."""
        for action in range(self.config.navigation.max_actions + 1):
            pose = self.pose_now()
            if self._ended(action, pose):
                return
            waypoint = self._waypoint(pose)
            if waypoint is None:
                return
            pick = self._pick(pose, waypoint)
            if pick is None:
                return
            if await self._act(action, pose, waypoint, pick):
                return

    def _ended(self, action: int, pose: Pose2D) -> bool:
        nav, result = self.config.navigation, self.result
        result.distance_to_goal_m = math.dist((pose.x_m, pose.y_m), self.maze.goal)
        result.time_s = self.clock.now_s() - self.started_s
        if result.distance_to_goal_m <= nav.goal_tolerance_m:
            result.success, result.stop_reason = True, "goal"
            return True
        if action == nav.max_actions:
            result.stop_reason = f"{nav.max_actions} actions"
            return True
        return False

    def _waypoint(self, pose: Pose2D) -> tuple[float, float] | None:
        grid = self.grids.plan
        here = (
            (pose.x_m, pose.y_m)
            if grid.free(pose.x_m, pose.y_m)
            else grid.nearest_free(pose.x_m, pose.y_m)
        )
        try:
            path = astar(grid, here, self.maze.goal)
        except NoPathError as err:
            self.result.stop_reason = f"no path: {err}"
            return None
        return waypoint_along(path, self.config.navigation.waypoint_distance_m)

    def _choose(
        self, predicted: np.ndarray, pose: Pose2D, waypoint: tuple[float, float]
    ) -> ActionChoice | None:
        nav = self.config.navigation
        return choose_action(
            pose, predicted, waypoint, self.grids.moves,
            displacement_var_m2=self.gp.displacement_var_m2(),
            uncertainty_weight=nav.uncertainty_weight, clear_grid=self.grids.clear,
            allowed=self.allowed, paths_m=self.paths,
        )  # fmt: skip

    def _pick(self, pose: Pose2D, waypoint: tuple[float, float]) -> _Pick | None:
        gp, nav = self.gp, self.config.navigation
        # A censored action's wall is still there for a pick from about where it started.
        here_blocked = [
            k for k, start in enumerate(self.blocked_starts)
            if start is not None and _near(start, pose, nav.blocked_radius_m)
        ]  # fmt: skip
        predicted = gp.mean(here_blocked)
        own: Callable[[], np.ndarray] = gp.mean
        choice = self._choose(predicted, pose, waypoint)
        source = ", mapped prior" if gp.uses_mapped_prior else ""
        if choice is None and gp.uses_mapped_prior:
            # A map that shrinks every move can leave none that gets out of a wall's
            # collision band (a damaged trial stopped there, seed 0): ask the records.
            predicted = gp.mean_over_records(here_blocked)
            own = gp.mean_over_records
            choice = self._choose(predicted, pose, waypoint)
            source = ", records: the mapped prior had no clear move"
        if choice is None:
            self.result.stop_reason = (
                "no controller moves without crossing a wall" if self.allowed.any()
                else "every controller is banned for tipping the robot (or near one that did)"
            )  # fmt: skip
            return None
        return _Pick(choice, predicted, own, source)

    async def _act(
        self, action: int, pose: Pose2D, waypoint: tuple[float, float], pick: _Pick
    ) -> bool:
        """Execute the pick, learn from it, record it; whether the trial ends there."""
        config, result = self.config, self.result
        assert self.judge is not None
        ticks = _ActionTicks(self.bus, self.world, action, judge=self.judge)
        index = pick.choice.index
        genotype = self.repertoire.genotypes[index]
        first_frame = len(result.path_xy)
        trace = await execute_controller(
            self.robot, PeriodicGaitController(genotype, config.controller), self.clock,
            control_hz=config.robot.control_hz, duration_s=config.controller.execution_s,
            on_tick=ticks, stop=ticks.stopped,
        )  # fmt: skip
        if ticks.tipped is not None and ticks.fall is None:
            result.tip_preemptions += 1
            # The daemon's ban (imagination.tip_ban_radius): its close relatives tip too.
            self.allowed[index] = False
            self.allowed &= ~near_any(self.repertoire.genotypes, genotype[None, :],
                                      config.imagination.tip_ban_radius)  # fmt: skip
            ticks.fall = await _crouch_then_stand(self.robot, self.clock, config, self.judge)
        end = self.pose_now()
        moved = end.relative_to(pose)
        learnable = ticks.fall is None and ticks.tipped is None
        if self.paths is not None and learnable and not ticks.touched and trace.completed:
            measured_path = path_in_start_frame(
                np.array(result.path_time_s[first_frame:]), np.array(result.path_xy[first_frame:]),
                (pose.x_m, pose.y_m, pose.yaw_rad), trace.start_s, trace.end_s,
                points=self.paths.shape[1],
            )  # fmt: skip
            if measured_path is not None:
                self.paths[index] = measured_path
        if learnable:
            self._learn(pick, ticks, pose, moved)
        result.actions += 1
        result.collisions += int(ticks.touched)
        result.action_ends_xy.append((end.x_m, end.y_m))
        if ticks.fall is not None or (ticks.touched and config.navigation.stop_on_collision):
            result.distance_to_goal_m = math.dist((end.x_m, end.y_m), self.maze.goal)
            result.time_s = self.clock.now_s() - self.started_s
            result.stop_reason = "collision" if ticks.fall is None else ticks.fall
            result.fell = ticks.fall is not None
        guess = pick.predicted[index]
        self.bus.publish(msg.EpisodeMessage(
            index=action, mode="explore", reason=f"rte: waypoint ({waypoint[0]:+.2f}, "
            f"{waypoint[1]:+.2f}){pick.source}",
            outcome="completed" if trace.completed else "preempted",
            genotype=genotype.tolist(), start=msg.pose_message(pose), end=msg.pose_message(end),
            descriptor_m=(moved.x_m, moved.y_m),
            fitness=arc_fitness(moved.x_m, moved.y_m, moved.yaw_rad), verdict="not judged",
            predicted_descriptor_m=(float(guess[0]), float(guess[1])), start_s=trace.start_s,
            end_s=trace.end_s, missed_ticks=trace.missed_ticks,
            max_lateness_s=trace.max_lateness_s, model_version=0,
        ))  # fmt: skip
        return result.stop_reason == "collision" or result.fell

    def _learn(self, pick: _Pick, ticks: _ActionTicks, pose: Pose2D, moved: Pose2D) -> None:
        """What the action teaches the GP (RTE), as navigation.collision_learning says."""
        nav = self.config.navigation
        if not nav.learning or (ticks.touched and nav.collision_learning == "ignored"):
            return
        doubted = ticks.touched and nav.collision_noise_var > 0
        measured = outcome_vector(moved.x_m, moved.y_m, moved.yaw_rad)
        censored = ticks.touched and nav.collision_learning == "censored"
        # Censored against the controller's own prediction, not the one a wall met near
        # here already shortened (what it would do with no wall in the way).
        index = pick.choice.index
        outcome = (censored_outcome(pick.own()[index], measured, ticks.into_walls(pose.yaw_rad))
                   if censored else measured)  # fmt: skip
        self.gp.observe(index, outcome,
                        noise_var=nav.collision_noise_var if doubted else None,
                        fits_prior=not ticks.touched,
                        measured=measured if censored else None)  # fmt: skip
        self.blocked_starts.append(pose if censored else None)


# A blocked action's measured outcome predicts its controller from within
# navigation.blocked_radius_m of where it started, if the robot is also turned within this of
# its heading then (the wall is then where it was, in the robot's frame).
BLOCKED_TURN_RAD = 0.5


def _tilt_verdict(watchdog: Watchdog, estimator: KalmanPoseEstimator, t_s: float) -> SafetyVerdict:
    """The watchdog's verdict on the estimated tilt at ``t_s`` (a fall, tipping, or fine; a
    maze has no zones)."""
    state = estimator.estimate(t_s)
    return watchdog.judge_state(distance_from_centre_m=0.0, tilt_rad=state.tilt_rad,
                                exploring=True, tilt_rate_rad_s=state.tilt_rate_rad_s)  # fmt: skip


async def _crouch_then_stand(
    robot: SimulatedQutee, clock: LoopClock, config: ExperimentConfig,
    judge: Callable[[float], SafetyVerdict],
) -> str | None:  # fmt: skip
    """After a tipping stop, as the daemon does: crouch ``watchdog.tip_crouch_s``, then stand.
    Returns why the robot counts as fallen by then, or None."""
    await hold_crouch(robot, clock, config.watchdog)
    await robot.stand()
    verdict = judge(clock.now_s())
    return verdict.detail if verdict.cause is SafetyCause.FALL else None


def _near(start: Pose2D, pose: Pose2D, radius_m: float) -> bool:
    """Whether ``pose`` is within ``radius_m`` of ``start`` and turned within
    :data:`BLOCKED_TURN_RAD` of it: a wall met from ``start`` is where it was."""
    turn = abs(math.remainder(pose.yaw_rad - start.yaw_rad, math.tau))
    return math.dist((start.x_m, start.y_m), (pose.x_m, pose.y_m)) <= radius_m and (
        turn <= BLOCKED_TURN_RAD
    )


class _ActionTicks:
    """Every control tick of an action: /joints and /command, whether a wall was hit (and
    which way), and the watchdog's tilt verdict, which stops the action on a fall or tipping."""

    def __init__(
        self, bus: Bus, world: QuteeSimulation, action: int,
        judge: Callable[[float], SafetyVerdict],
    ) -> None:  # fmt: skip
        self.bus, self.world, self.action = bus, world, action
        self.touched = False
        self._judge = judge
        self.fall: str | None = None  # why the robot counts as fallen, once it does
        self.tipped: str | None = None  # why the action was stopped for tipping
        self.stopped = asyncio.Event()  # stops the action (a fall or tipping)
        self._normals: list[tuple[float, float]] = []  # into the walls touched, world frame

    def into_walls(self, yaw_rad: float) -> np.ndarray:
        """The distinct directions into the walls touched, in a frame turned by ``yaw_rad``
        (the action's start pose): (k, 2)."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        world = distinct_directions(np.array(self._normals).reshape(-1, 2))
        return world @ np.array([[c, -s], [s, c]])  # rows: R(-yaw) n

    def __call__(self, time_s: float, joints, targets: np.ndarray) -> None:  # type: ignore[no-untyped-def]
        self.bus.publish(msg.JointsMessage(
            time_s=time_s, positions_rad=joints.positions_rad.tolist(),
            velocities_rad_s=joints.velocities_rad_s.tolist(),
        ))  # fmt: skip
        self.bus.publish(
            msg.CommandMessage(time_s=time_s, episode=self.action, targets_rad=targets.tolist())
        )
        if not self.stopped.is_set():
            verdict = self._judge(time_s)
            if verdict.cause is SafetyCause.FALL:
                self.fall = verdict.detail
            elif verdict.cause is SafetyCause.TIPPING:
                self.tipped = verdict.detail
            if self.fall is not None or self.tipped is not None:
                self.stopped.set()
        if self.world.touching_walls():
            self.touched = True
            self._normals.extend(self.world.wall_contact_normals())


def navigate(
    run_path: Path, maze: Maze, *, trials: int, damage_leg: int | None, learning: bool | None,
    damage_kind: str = "limp", overrides: Sequence[str | tuple[str, object]] = (),
    controllers: int | None = None, out: TextIO | None = None, folder: Path | None = None,
) -> tuple[list[TrialResult], Path]:  # fmt: skip
    """``trials`` trials with the repertoire of the run at ``run_path``; returns the
    results and the folder they were written to (``folder``, a new or empty one, or a new
    one under the run's ``navigation/``)."""
    from replay.navigation_plot import draw_navigation

    repertoire, run_config = load_repertoire(run_path)
    learn = [("navigation.learning", learning)] if learning is not None else []
    config = config_from_mapping(
        apply_overrides(config_to_mapping(run_config), [*overrides, *learn])
    )
    if trials < 1:
        raise ValueError(f"trials = {trials}: must be >= 1")
    check_damage(damage_leg, damage_kind)  # a wrong leg fails before anything runs
    paths_found: ControllerPaths | None = None
    if config.navigation.move_check == "path" or config.navigation.max_recorded_tilt_rad > 0:
        repertoire, paths_found = repertoire.with_recorded_paths(Path(run_path))
    if controllers is not None:
        repertoire = repertoire.subset(controllers, rng_for(config.run.seed, "navigation/subset"))
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%d-%H%M%S")
    label = (
        f"{stamp}-{maze.name}"
        + (f"-damage-leg{damage_leg}" if damage_leg else "")
        + (f"-{damage_kind}" if damage_leg and damage_kind != "limp" else "")
        + ("" if config.navigation.learning else "-no-learning")
    )
    if folder is None:
        folder = _new_folder(RunDirectory(Path(run_path)).path / "navigation", label)
    else:
        folder.mkdir(parents=True, exist_ok=True)
        if any(folder.iterdir()):
            raise ValueError(f"--out {folder}: not empty (give a new or an empty folder)")
    if out is not None:
        damage = f", leg {damage_leg} damaged ({damage_kind})" if damage_leg else ""
        learning_text = "on" if config.navigation.learning else "off"
        print(f"navigating {maze.name} with {len(repertoire)} controllers of "
              f"{repertoire.source} (learning {learning_text}{damage}): {folder}",
              file=out, flush=True)  # fmt: skip
        if paths_found is not None and config.navigation.move_check == "path":
            print(f"moves checked along the body paths the run recorded: found for "
                  f"{paths_found.found} of {len(paths_found.paths_m)} controllers in "
                  f"{paths_found.seconds:.0f} s (the others: the straight line)",
                  file=out, flush=True)  # fmt: skip
        limit = config.navigation.max_recorded_tilt_rad
        if limit > 0:
            near = int(repertoire.near_tipping(limit).sum())
            none = not repertoire.left_out(limit).any() and near > 0
            print(f"left out: {near} of {len(repertoire)} controllers tilted the robot "
                  f"past {limit:g} rad in the run's recording (navigation."
                  f"max_recorded_tilt_rad)" + (": that is all, so none is" if none else ""),
                  file=out, flush=True)  # fmt: skip
    results = []
    for k in range(trials):
        record = RunDirectory.at(folder / f"trial-{k}")
        trial_config = dataclasses.replace(
            config, run=dataclasses.replace(config.run, seed=config.run.seed + k)
        )
        results.append(run_trial(trial_config, maze, repertoire, trial=k, damage_leg=damage_leg,
                                 damage_kind=damage_kind, record_in=record, out=out))  # fmt: skip
    _write_results(folder / "results.csv", results)
    draw_navigation(maze, results, folder / "paths.png",
                    title=f"{repertoire.source}: {label}", config=config)  # fmt: skip
    return results, folder


def _new_folder(parent: Path, label: str) -> Path:
    """``parent/label``, made now; ``label-2``, ``-3``... if another navigation of the same
    run took that name in the same second (two started side by side)."""
    parent.mkdir(parents=True, exist_ok=True)
    for n in itertools.count(1):
        folder = parent / (label if n == 1 else f"{label}-{n}")
        try:
            folder.mkdir()
        except FileExistsError:
            continue
        return folder
    raise AssertionError("unreachable")


def _write_results(path: Path, results: Sequence[TrialResult]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(
            [
                "trial",
                "success",
                "actions",
                "time_s",
                "collisions",
                "fell",
                "tip_preemptions",
                "distance_to_goal_m",
                "stop_reason",
            ]
        )
        for r in results:
            writer.writerow([
                r.trial, int(r.success), r.actions, f"{r.time_s:.1f}", r.collisions, int(r.fell),
                r.tip_preemptions,
                f"{r.distance_to_goal_m:.3f}", r.stop_reason,
            ])  # fmt: skip
