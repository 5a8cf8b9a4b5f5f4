"""A learning session: concurrent tasks on one event loop, meeting on the bus.

:class:`Session` owns, in one task group:

- the **estimator** task: mocap frames into the Kalman estimator; publishes ``/mocap`` and,
  once the run frame is set, ``/state``;
- the **watchdog**: subscribed to ``/state`` (in-process, so it acts on the very state the
  estimator produced) and checking mocap freshness at the control rate; it preempts an
  exploring controller that leaves the exploration zone and stops the robot on a fall, on
  leaving the recovery zone or on stale mocap (:mod:`scheduler.watchdog`), publishing
  ``/safety``;
- the **heartbeat**: ``/status`` every ``watchdog.status_period_s``;
- the **operator**: ``/control`` commands from other processes (pause, resume, stop);
- the **executor** (the session's body): asks the algorithm for a plan, streams it
  (``/joints``, ``/command``), measures the outcome and publishes ``/episode``,
  ``/transitions`` and ``/archive``;
- the **learner** (model variants): the schedule of the learner node, which trains and
  imagines in a process of its own (:mod:`scheduler.learner.client`), publishing ``/model``
  and ``/candidates``. With ``run.schedule = "concurrent"`` it works while the robot walks;
  with ``"sequential"`` the executor awaits it between executions, as in the paper (the
  robot stands meanwhile, the other tasks go on). On a bus without zenoh (tests, benches)
  the node runs on threads beside the session (:class:`scheduler.learner.node.LearnerNode`).

A preempted execution is not judged by the archive (its displacement is not a 5 s
behaviour) but its transitions still go to the replay buffer. After a stop the robot stands
and learning halts: until an operator ``resume`` (``watchdog.on_safety_stop = "halt"``), or
for good (``"end"``, the default in simulation, where nobody carries the robot back).

The session ends on the evaluation or time budget, an operator ``stop``, :meth:`request_stop`
(the daemon's signal handler), or a stop that ends the run. Poses are in the *run frame*: the
robot's pose when the run started is the origin, heading along +x.

After every execution, before its ``/episode`` is published, ``checkpoint`` (if given) is
called with the algorithm, the buffer and the run's :class:`~replay.checkpoint.RunProgress`
(the learner's imagination fetched first, so the state is of one moment). A session
resumed from a checkpoint (``resume``) continues its episode numbering, run time and run
frame, and its learner is synced from the checkpoint's model and imagination.

What it delegates: the supervision state (:mod:`scheduler.supervisor`), pose tracking
(:mod:`scheduler.pose_tracking`), the episode report and its messages
(:mod:`scheduler.episode`), streaming a controller (:mod:`scheduler.execution`), the
learner (:mod:`scheduler.learner.client`). What stays is the wiring of the tasks and the
executor's loop, which reads the state of all of them.
"""

# Long module: the executor's loop reads every task's state; split, it would pass it around.

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable

import numpy as np

from drivers.interface import DriverError, JointState, MocapSource, RobotDriver
from replay.buffer import TransitionBuffer
from replay.checkpoint import CheckpointWriteError, RunProgress
from rfqd_rt import messages as msg
from rfqd_rt.algorithm import RFQD, Context, Outcome, Plan, TellReport, TipCheckRequest
from rfqd_rt.config import ExperimentConfig
from rfqd_rt.controller import PeriodicGaitController
from rfqd_rt.messages import pose_message
from rfqd_rt.pose import Pose2D
from rfqd_rt.recovery import Mode
from rfqd_rt.task import arc_fitness, descriptor
from rfqd_rt.transitions import TrainReport, execution_transitions
from scheduler.episode import (
    STOP_REASON_OF_CAUSE,
    EpisodeReport,
    SessionSummary,
    StopReason,
    elites_message,
    episode_messages,
)
from scheduler.estimator import KalmanPoseEstimator
from scheduler.execution import execute_controller, full_state, hold_crouch
from scheduler.learner.client import LearnerClient, LearnerState
from scheduler.pose_tracking import PoseTracker
from scheduler.protocol import learner as proto
from scheduler.runtime.bus import Bus
from scheduler.runtime.clock import LoopClock
from scheduler.runtime.errors import StartupError
from scheduler.runtime.taskgroup import owned_tasks
from scheduler.supervisor import Supervision, Supervisor
from scheduler.watchdog import SafetyAction, SafetyCause, SafetyVerdict, Watchdog

__all__ = ["NoMocapError", "Session"]


class NoMocapError(StartupError):
    """The mocap stream gave no usable frame: the robot's pose is unknown."""


# How long to wait for the first mocap frame before declaring the stream dead (s).
_FIRST_FRAME_TIMEOUT_S = 2.0
# Candidates shown on /candidates (the best few by predicted novelty is all a monitor needs).
_CANDIDATES_SHOWN = 16


def _loop_time_or_zero() -> float:
    try:
        return asyncio.get_running_loop().time()
    except RuntimeError:  # constructed outside a loop (tests): run() sets the start
        return 0.0


def _halts_on_stop(config: ExperimentConfig) -> bool:
    choice = config.watchdog.on_safety_stop
    if choice == "auto":
        return config.run.robot != "sim"
    return choice == "halt"


class Session:
    """One run of ``algorithm`` on a robot (module docstring); :meth:`run` once."""

    def __init__(
        self,
        *,
        config: ExperimentConfig,
        robot: RobotDriver,
        mocap: MocapSource,
        algorithm: RFQD,
        bus: Bus | None = None,
        buffer: TransitionBuffer | None = None,
        on_episode: Callable[[EpisodeReport], None] = lambda report: None,
        on_train: Callable[[TrainReport], None] = lambda report: None,
        on_learner: Callable[[str, str], None] = lambda state, why: None,
        checkpoint: Callable[[RFQD, TransitionBuffer, RunProgress], object] | None = None,
        resume: RunProgress | None = None,
        segment: int = 1,
    ) -> None:
        self.config = config
        self.robot = robot
        self.mocap = mocap
        self.algorithm = algorithm
        self.bus = bus if bus is not None else Bus(config.run.name)
        self.buffer = (
            buffer if buffer is not None else TransitionBuffer(config.model.buffer_capacity)
        )
        self.on_episode = on_episode
        self.on_train = on_train
        self.on_learner = on_learner
        self.checkpoint = checkpoint
        self.segment = segment
        self.clock = LoopClock()
        self.estimator = KalmanPoseEstimator(config.estimator, config.mocap)
        self.tracker = PoseTracker(
            self.estimator, self.bus, self.clock,
            origin=resume.frame_origin if resume is not None else None,
        )  # fmt: skip
        self.watchdog = Watchdog.from_config(
            config,
            preempt_on_exploration_exit=(
                config.watchdog.preempt_on_exploration_exit and algorithm.spec.uses_recovery
            ),
        )
        # Run time carried over from earlier segments of the run (resume).
        self._run_time_offset_s = resume.run_time_s if resume is not None else 0.0
        self.supervisor = Supervisor()  # pause, halt, stop, preempt
        self._executing: Plan | None = None
        self._prefetch_at_s: float | None = None  # when to ask for the next shortlist
        # Only *leaving* the zone preempts: an exploring controller that starts outside it
        # (no archive yet to recover with) would otherwise be cut at its first tick, forever.
        self._started_inside = False
        self._outside_exploration_zone = False
        self.safety_counts: dict[SafetyCause, int] = {}  # stops and preemptions, by cause
        self._held_back_at = -1  # the episode of the last "hold" event
        # Set again by run(); from here already so that the run clock (run_time_s, the
        # recorder's log time) is right for anything recorded before the session starts.
        self._started_s = _loop_time_or_zero()
        self.episodes = resume.episodes if resume is not None else 0
        self.preempted = resume.preempted if resume is not None else 0
        self.safety_events = 0
        self.failure: str | None = None  # what broke, when the run ended for it (fail())
        self.status_mode: str = "starting"
        self._last_state: np.ndarray | None = None  # at the start of the latest plan
        self._candidates_published_at = -1
        self._last_messages: tuple[msg.EpisodeMessage, msg.ArchiveMessage] | None = None
        self.learner: LearnerClient | None = None
        self.learner_node = None  # the in-process node, on a bus without zenoh
        if algorithm.spec.uses_model:
            self.learner = LearnerClient(
                config=config, bus=self.bus, algorithm=algorithm, buffer=self.buffer,
                episodes=lambda: self.episodes, reference_state=lambda: self._last_state,
                on_trained=self._trained, on_imagined=self._imagined,
                on_change=self._learner_changed,
            )  # fmt: skip

    def run_time_s(self) -> float:
        """Time since the run started, over all its segments (s)."""
        return self.run_time_at(self.clock.now_s())

    def run_time_at(self, loop_time_s: float) -> float:
        """The run time of a moment of the loop's clock (what messages carry, ``*_s``)."""
        return loop_time_s - self._started_s + self._run_time_offset_s

    # -- operator and signals ------------------------------------------------------------------

    def request_stop(self, reason: str = StopReason.REQUESTED) -> None:
        """Abort the current controller, stand the robot and end the session."""
        self.supervisor.stop(reason)

    def _on_control(self, message: msg.ControlMessage) -> None:
        if message.command == "stop":
            self.request_stop(StopReason.OPERATOR)
        elif message.command == "pause":
            self.supervisor.pause()
        elif message.command == "resume" and self.supervisor.resume():
            self._publish_safety("resume", f"operator resume ({message.sender or 'anonymous'})")

    # -- watchdog ------------------------------------------------------------------------------

    def _publish_safety(self, event: str, cause: str, pose: Pose2D | None = None) -> None:
        self.safety_events += 1
        self.bus.publish(
            msg.SafetyMessage(
                time_s=self.clock.now_s(), event=event, cause=cause,  # type: ignore[arg-type]
                pose=pose_message(pose) if pose is not None else None,
                distance_from_centre_m=pose.distance_from_origin_m() if pose else None,
            )
        )  # fmt: skip

    def _act(self, verdict: SafetyVerdict, pose: Pose2D | None, *, event: str = "stop") -> None:
        supervisor = self.supervisor
        if verdict.action is SafetyAction.STOP and supervisor.halt_for(verdict):
            self.safety_counts[verdict.cause] = self.safety_counts.get(verdict.cause, 0) + 1
            self._publish_safety(event, verdict.detail, pose)
        elif (
            verdict.action is SafetyAction.PREEMPT
            and self._executing is not None
            # A controller that started outside is not preempted for being outside; one
            # that tips is, wherever it started.
            and (self._started_inside or verdict.cause is SafetyCause.TIPPING)
            and supervisor.preempt_for(verdict.cause, self.clock.now_s())
        ):
            self.safety_counts[verdict.cause] = self.safety_counts.get(verdict.cause, 0) + 1
            self._publish_safety("preemption", verdict.detail, pose)

    def _on_state(self, state: msg.StateMessage) -> None:
        outside = state.distance_from_centre_m > self.watchdog.exploration_radius_m
        if outside and not self._outside_exploration_zone:
            # Informational, in any mode: the robot crossed the exploration ring outwards.
            pose = Pose2D(state.pose.x_m, state.pose.y_m, state.pose.yaw_rad)
            self._publish_safety("zone_exit", "left the exploration zone", pose)
        self._outside_exploration_zone = outside
        exploring = self._executing is not None and self._executing.mode is Mode.EXPLORE
        verdict = self.watchdog.judge_state(
            distance_from_centre_m=state.distance_from_centre_m, tilt_rad=state.tilt_rad,
            exploring=exploring, jump_m=state.jump_m, coasting_s=state.coasting_s,
            tilt_rate_rad_s=state.tilt_rate_rad_s,
        )  # fmt: skip
        pose = Pose2D(state.pose.x_m, state.pose.y_m, state.pose.yaw_rad)
        if verdict.action is SafetyAction.HOLD_BACK:
            # Said once per execution (and between two), kept on the bus and in the record.
            if self._held_back_at != self.episodes:
                self._held_back_at = self.episodes
                self._publish_safety("hold", verdict.detail, pose)
            return
        self._act(verdict, pose)

    async def _watch_freshness(self) -> None:
        await self.tracker.ready.wait()
        async for tick in self.clock.ticks(1.0 / self.config.robot.control_hz):
            last = self.estimator.fresh_since_s()
            verdict = self.watchdog.judge_freshness(
                now_s=tick.deadline_s, last_frame_s=last,
                last_rejection=self.estimator.last_rejection,
            )  # fmt: skip
            self._act(verdict, None)

    # -- estimator and heartbeat ---------------------------------------------------------------

    def _mode_now(self) -> str:
        if self.supervisor.held:
            return self.supervisor.state.value  # stopping, halted, paused
        if self._executing is not None:
            return self._executing.mode.value
        return self.status_mode

    async def _heartbeat(self) -> None:
        async for tick in self.clock.ticks(self.config.watchdog.status_period_s):
            self.publish_status(tick.index)

    @property
    def dropped_messages(self) -> int:
        """Payloads from outside that did not decode or validate: bus keys and mocap."""
        return self.bus.dropped + self.mocap.malformed

    def publish_status(self, heartbeat: int = 0) -> None:
        learner = self.learner
        self.bus.publish(
            msg.StatusMessage(
                time_s=self.clock.now_s(), heartbeat=heartbeat, mode=self._mode_now(),  # type: ignore[arg-type]
                evaluations=self.algorithm.evaluations, preempted=self.preempted,
                uptime_s=self.clock.now_s() - self._started_s,
                model_version=self.algorithm.model_version, dropped_messages=self.dropped_messages,
                learner=learner.state.value if learner is not None else "none",  # type: ignore[arg-type]
                learner_activity=learner.activity if learner is not None else "none",  # type: ignore[arg-type]
                **self.safety_figures(), disagreement_scale=self._disagreement_scale(),
                exploration_radius_m=self.config.zones.exploration_radius_m,
                recovery_radius_m=self.config.zones.recovery_radius_m,
            )
        )  # fmt: skip

    def _disagreement_scale(self) -> float | None:
        calibration = self.algorithm.calibration
        if not (self.algorithm.spec.uses_model and calibration.enabled):
            return None
        return calibration.scale

    def safety_figures(self) -> dict[str, float]:
        """Falls, recovery-zone exits and tip preemptions of this segment, and per hour."""
        hours = max(self.clock.now_s() - self._started_s, 1e-9) / 3600.0
        falls = self.safety_counts.get(SafetyCause.FALL, 0)
        exits = self.safety_counts.get(SafetyCause.LEFT_RECOVERY_ZONE, 0)
        return {
            "falls": falls, "zone_exits": exits,
            "tip_preemptions": self.safety_counts.get(SafetyCause.TIPPING, 0),
            "falls_per_hour": falls / hours, "zone_exits_per_hour": exits / hours,
        }  # fmt: skip

    def _start_learner(self) -> None:
        """Start the learner client, and on a bus without zenoh the node beside it."""
        learner = self.learner
        assert learner is not None
        learner.start()
        if not self.bus.remote:
            from scheduler.learner.node import LearnerNode

            self.learner_node = LearnerNode(self.bus, name="in-process")
            self.learner_node.start()
            learner.attach_in_process()

    # -- executor ------------------------------------------------------------------------------

    async def _first_estimate(self) -> None:
        try:
            async with asyncio.timeout(_FIRST_FRAME_TIMEOUT_S):
                await self.tracker.ready.wait()
        except TimeoutError:
            raise NoMocapError(
                f"no motion-capture frame within {_FIRST_FRAME_TIMEOUT_S} s of standing: "
                "is the mocap stream running and tracking the robot?"
            ) from None

    def _pose_now(self) -> Pose2D:
        return self.tracker.pose_now()

    async def _context(self) -> Context:
        joints = await self.robot.read_joint_state()
        return Context(pose=self._pose_now(), state=full_state(self.tracker.body_now(), joints))

    def _on_tick(self, time_s: float, joints: JointState, targets_rad: np.ndarray) -> None:
        if self._prefetch_at_s is not None and time_s >= self._prefetch_at_s:
            self._prefetch_at_s = None
            assert self.learner is not None
            assert self._executing is not None
            context = Context(
                pose=self._pose_now(), state=full_state(self.tracker.body_now(), joints)
            )
            self.learner.prefetch(context, self._executing.genotype)
        self.bus.publish(
            msg.JointsMessage(
                time_s=time_s, positions_rad=joints.positions_rad.tolist(),
                velocities_rad_s=joints.velocities_rad_s.tolist(),
            )
        )  # fmt: skip
        targets = targets_rad.tolist()
        self.bus.publish(
            msg.CommandMessage(time_s=time_s, episode=self.episodes, targets_rad=targets)
        )

    async def _safe_pose(self) -> None:
        """Stand; if the driver cannot even do that, go limp (the robot sinks to the floor);
        if it cannot do that either, the fault is already reported and nothing more can be
        done from here."""
        try:
            await self.robot.stand()
        except DriverError:
            with contextlib.suppress(DriverError):
                await self.robot.set_torque(False)

    async def _crouch_then_stand(self) -> None:
        """After a tipping preemption: crouch for ``watchdog.tip_crouch_s``, then stand
        (:func:`scheduler.execution.hold_crouch` says why)."""
        # A driver that cannot crouch: _safe_pose stands, or goes limp if it cannot either.
        with contextlib.suppress(DriverError):
            await hold_crouch(self.robot, self.clock, self.config.watchdog)
        await self._safe_pose()

    async def _wait_for_operator(self) -> None:
        """Stand still until resume or stop."""
        await self._safe_pose()
        await self.supervisor.wait_while_held()

    def _trained(self, outcome: proto.TrainOutcome) -> None:
        self.on_train(
            TrainReport(
                transitions=outcome.transitions, epochs=outcome.epochs,
                train_nll=outcome.train_nll, holdout_mse=outcome.holdout_mse,
                holdout_nll=outcome.holdout_nll,
                holdout_nll_before=(
                    outcome.holdout_nll_before
                    if outcome.holdout_nll_before is not None else math.nan
                ),
                duration_s=outcome.duration_s,
            )
        )  # fmt: skip

    def _imagined(self, outcome: proto.CommitOutcome) -> None:
        # At most once per evaluation: a monitor needs no more, and the loop has better to do.
        if self._candidates_published_at == self.algorithm.evaluations:
            return
        self._candidates_published_at = self.algorithm.evaluations
        self.bus.publish(
            msg.CandidatesMessage(
                model_version=outcome.model_version, count=outcome.candidates,
                imagined_evaluations=outcome.imagined_evaluations,
                descriptors_m=outcome.descriptors_m, disagreement_m=outcome.disagreement_m,
            )
        )  # fmt: skip

    def _learner_changed(self, state: LearnerState, why: str) -> None:
        stopping = self.supervisor.stop_reason
        if state is LearnerState.LOST and stopping is not None:
            # A SIGTERM to the process group (systemd, timeout, kill -TERM -PGID) reaches
            # the spawned learner as well as the daemon: it leaves while the run stops.
            why = f"{why} (the run is stopping: {stopping})"
        self.on_learner(state.value, why)
        self.publish_status()  # now, not at the next heartbeat

    async def _plan(self, context: Context) -> tuple[Plan, Context]:
        """The plan from ``context`` (in the sequential schedule after the learner's work,
        from the context once it is done: the robot stood meanwhile)."""
        self._last_state = context.state
        learner = self.learner
        if learner is not None:
            learner.wake()
            if self.config.run.schedule == "sequential" and learner.has_work():
                # The robot stands while the learner works (held in the last gait's
                # posture, servos under load creep the robot over the floor).
                await asyncio.gather(self.robot.stand(), learner.between_executions())
                context = await self._context()
                self._last_state = context.state
        request = self.algorithm.plan(context)
        while not isinstance(request, Plan):
            if isinstance(request, TipCheckRequest):
                tipping = (
                    await learner.predicted_tipping(context, request.genotypes) if learner else None
                )
                request = self.algorithm.complete_tip_check(context, request, tipping)
            else:
                selection = await learner.select(context, request.purpose) if learner else None
                request = self.algorithm.complete(context, request, selection)
        return request, context

    async def _plan_interruptibly(self, context: Context) -> tuple[Plan, Context] | None:
        """:meth:`_plan`, abandoned (None) if a stop, halt or pause comes meanwhile."""
        preempt = self.supervisor.preempt
        preempt.clear()  # set again by any of them from here on
        planning = asyncio.ensure_future(self._plan(context))
        interrupted = asyncio.ensure_future(preempt.wait())
        try:
            await asyncio.wait([planning, interrupted], return_when=asyncio.FIRST_COMPLETED)
        finally:
            interrupted.cancel()
        if planning.done() and not self.supervisor.held:
            return planning.result()
        planning.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await planning
        return None

    def _tell(self, plan: Plan, outcome: Outcome) -> TellReport:
        told = self.algorithm.tell(plan, outcome)
        if self.learner is not None:
            self.learner.told(plan, self.episodes)
        return told

    def _driver_fault(self, fault: DriverError) -> None:
        """A driver that failed after its own retries: a safety stop (``fault`` event)."""
        self._act(
            SafetyVerdict(SafetyAction.STOP, SafetyCause.DRIVER_FAULT, f"driver fault: {fault}"),
            self._pose_now(),
            event="fault",
        )

    async def _execute_guarded(self, plan: Plan, start: Pose2D) -> EpisodeReport | None:
        """:meth:`_execute`, turning a driver fault into a safety stop (and no episode)."""
        try:
            return await self._execute(plan, start)
        except DriverError as fault:
            self._driver_fault(fault)
            return None

    async def _execute(self, plan: Plan, start: Pose2D) -> EpisodeReport:
        config = self.config
        supervisor = self.supervisor
        supervisor.start_execution()
        self._started_inside = start.distance_from_origin_m() <= self.watchdog.exploration_radius_m
        self._executing = plan
        self._prefetch_at_s = None
        learner = self.learner
        if learner is not None and config.run.schedule == "concurrent":
            # The next BSP shortlist is asked for before this controller ends.
            duration = config.controller.execution_s
            self._prefetch_at_s = self.clock.now_s() + max(
                0.0, duration - learner.prefetch_lead_s()
            )
        try:
            trace = await execute_controller(
                self.robot, PeriodicGaitController(plan.genotype, config.controller), self.clock,
                control_hz=config.robot.control_hz, duration_s=config.controller.execution_s,
                observe_body=self.tracker.body_now, stop=supervisor.preempt, on_tick=self._on_tick,
            )  # fmt: skip
        finally:
            self._executing = None
        tipped = supervisor.preempted_for is SafetyCause.TIPPING
        if tipped and supervisor.state is not Supervision.HALTED:
            await self._crouch_then_stand()  # settle on its feet before the next one
        end = self._pose_now()
        bd = descriptor(start, end)
        turn = end.relative_to(start).yaw_rad
        fitness = arc_fitness(float(bd[0]), float(bd[1]), turn)
        transitions = execution_transitions(
            trace.states, plan.genotype, config.controller,
            control_hz=config.robot.control_hz, step_hz=config.model.step_hz,
        )  # fmt: skip
        self.buffer.add(transitions, execution=self.episodes)
        self.bus.publish(
            msg.TransitionsMessage(
                episode=self.episodes, states=transitions.states.tolist(),
                actions=transitions.actions.tolist(), next_states=transitions.next_states.tolist(),
            )
        )  # fmt: skip
        told = None
        if trace.completed:
            told = self._tell(
                plan, Outcome(fitness=fitness, descriptor=bd, heading_change_rad=turn)
            )
        else:
            self.preempted += 1
            if tipped:
                # Never again: unjudged, it would stay the BSP's best pick (found by
                # bench/reliability/soak.py: 1,990 preemptions in a row of nearly one controller).
                self.algorithm.discard(plan)
                if self.learner is not None:
                    self.learner.told(plan, self.episodes, tipped=True)
            elif self.learner is not None:
                self.learner.wake()
        latency = None
        if supervisor.preempted_at_s is not None and not trace.completed:
            latency = trace.end_s - supervisor.preempted_at_s
        return EpisodeReport(
            index=self.episodes, plan=plan, start=start, end=end, descriptor=bd, fitness=fitness,
            trace=trace, told=told, metrics=self.algorithm.metrics(),
            model_version=self.algorithm.model_version, preempt_latency_s=latency,
            evaluations=self.algorithm.evaluations,
        )  # fmt: skip

    async def _checkpoint(self, pose: Pose2D) -> None:
        """Checkpoint now, the robot at ``pose`` (after an execution, and at a clean end so
        that a resume's run time starts where this segment's ended)."""
        frame = self.tracker.frame
        if self.checkpoint is None or frame is None:
            return
        last = self._last_messages
        progress = RunProgress(
            episodes=self.episodes, preempted=self.preempted, run_time_s=self.run_time_s(),
            frame_origin=frame.origin, last_pose=pose, segment=self.segment,
            last_episode_json=last[0].model_dump_json() if last else None,
            last_archive_json=last[1].model_dump_json() if last else None,
        )  # fmt: skip
        if self.learner is not None:
            await self.learner.snapshot()
        try:
            self.checkpoint(self.algorithm, self.buffer, progress)
        except CheckpointWriteError as err:
            self.fail(str(err))

    def fail(self, problem: str) -> None:
        """What the run relies on broke (a checkpoint or the recording could not be
        written): stand the robot and end the run, saying why (the daemon exits 2)."""
        if self.failure is None:
            self.failure = problem
        self.request_stop(StopReason.FAILURE)

    async def _episodes(self) -> str:
        """The executor: episodes until a reason to stop, which it returns."""
        config = self.config
        budget = config.run.evaluations or math.inf
        deadline = (  # the time budget is the whole run's, over its segments
            self._started_s - self._run_time_offset_s + config.run.duration_s
            if config.run.duration_s > 0
            else math.inf
        )
        halts = _halts_on_stop(config)
        supervisor = self.supervisor
        while True:
            if supervisor.stop_reason is not None:
                return supervisor.stop_reason
            if self.algorithm.evaluations >= budget:
                return StopReason.EVALUATIONS
            if self.clock.now_s() >= deadline:
                return StopReason.DURATION
            if supervisor.halt is not None:
                if not halts:
                    return STOP_REASON_OF_CAUSE.get(supervisor.halt.cause, supervisor.halt.detail)
                await self._wait_for_operator()
                continue
            if supervisor.state is Supervision.PAUSED:
                await self._wait_for_operator()
                continue
            try:
                context = await self._context()
                planned = await self._plan_interruptibly(context)
            except DriverError as fault:
                self._driver_fault(fault)
                continue
            # A stop, halt or pause while the plan was made (the sequential schedule waits
            # for the learner meanwhile) wins: nothing starts after it.
            if planned is None or self.clock.now_s() >= deadline:
                continue
            plan, context = planned
            if plan.mode is Mode.STOP:
                self._act(
                    SafetyVerdict(
                        SafetyAction.STOP,
                        SafetyCause.LEFT_RECOVERY_ZONE,
                        "left the recovery zone: " + plan.reason,
                    ),
                    context.pose,
                )
                continue
            self.status_mode = plan.mode.value
            report = await self._execute_guarded(plan, context.pose)
            if report is None:
                continue
            self.episodes += 1
            messages = episode_messages(report, self.algorithm.evaluations)
            self._last_messages = messages
            await self._checkpoint(report.end)
            for message in messages:
                self.bus.publish(message)
            self.bus.publish(elites_message(self.algorithm.archive, self.algorithm.evaluations))
            self.on_episode(report)

    async def run(self) -> SessionSummary:
        """Stand, then run episodes until a stop reason; stand again and summarise."""
        self._started_s = self.clock.now_s()
        control = self.bus.subscribe(msg.ControlMessage, self._on_control)
        states = self.bus.subscribe(msg.StateMessage, self._on_state, remote=False)
        try:
            async with owned_tasks() as tasks:
                helpers = [
                    tasks.create_task(self.tracker.track(self.mocap), name="estimator"),
                    tasks.create_task(self._watch_freshness(), name="watchdog"),
                    tasks.create_task(self._heartbeat(), name="heartbeat"),
                ]
                if self.learner is not None:
                    self._start_learner()
                    if self.learner_node is not None:
                        helpers.append(tasks.create_task(self.learner_node.run(), name="node"))
                    if self.config.run.schedule == "concurrent":
                        helpers.append(tasks.create_task(self.learner.run(), name="learner"))
                try:
                    await self.robot.set_torque(True)
                    await self.robot.stand()
                    await self._first_estimate()
                    reason = await self._episodes()
                    self.status_mode = "stopping"
                    await self._safe_pose()
                    final = self._pose_now()
                    await self._checkpoint(final)
                finally:
                    for helper in helpers:
                        helper.cancel()
            self.publish_status()
        finally:
            if self.learner is not None:
                await self.learner.close()
            if self.learner_node is not None:
                self.learner_node.close()
            control.close()
            states.close()
        algorithm = self.algorithm
        return SessionSummary(
            evaluations=algorithm.evaluations,
            preempted=self.preempted,
            stop_reason=reason,
            simulated_s=self.clock.now_s() - self._started_s,  # this segment's
            final_pose=final,
            metrics=algorithm.metrics(),
            mode_counts=dict(algorithm.mode_counts),
            imagined_evaluations=(
                self.learner.stats.imagined_evaluations if self.learner is not None else 0
            ),
            model_version=algorithm.model_version,
            safety_events=self.safety_events,
            dropped_messages=self.dropped_messages,
            failure=self.failure,
        )
