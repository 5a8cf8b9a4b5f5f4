"""The ``rfqd-rt`` command line.

Commands:
    rfqd-rt run      the daemon: learn on the robot (simulated by default), on the bus
    rfqd-rt monitor  live view of a running daemon (or --json lines of its messages)
    rfqd-rt pause    pause a running daemon after standing the robot
    rfqd-rt continue  go on after a pause or a safety halt (was ``resume``, still accepted)
    rfqd-rt stop     stop a running daemon (as SIGINT does)
    rfqd-rt replay   republish a recorded run onto the bus, or print it as JSON lines
    rfqd-rt report   PNG figures and a summary of a run (--compare: several runs overlaid)
    rfqd-rt config   print the resolved configuration as TOML
    rfqd-rt learner  the learner node on its own (another machine, a GPU): training, imagination
    rfqd-rt calibrate  measure the learner's cost model on this machine, printed as TOML
    rfqd-rt check-hardware  what is on the servo bus and the mocap stream ([servos], [tracker])
    rfqd-rt navigate a run's repertoire through a maze (A* + Reset-free Trial-and-Error)
    rfqd-rt router   zenoh's router, for daemons, learners and monitors on several machines
    rfqd-rt fleet    several simulated robots, one learner, one shared repertoire

Every command takes ``--config PATH`` (default ``./config.toml``) and ``--set section.key=value``
(repeatable) to override single keys; ``run`` also has shortcuts for the keys changed most.

Why ~720 lines: most of it is the argparse declaration of every command with its help text
(what ``--help`` prints); each command's body is a few lines that import its module lazily
(so ``rfqd-rt --help`` imports no torch, zenoh or pybullet).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import tomli_w

from drivers.errors import DriverError
from rfqd_rt.config import (
    ConfigError,
    ExperimentConfig,
    RunConfig,
    config_to_mapping,
    parse_config,
)
from rfqd_rt.config_schema import choices_of
from scheduler.runtime.errors import BusError

__all__ = ["main"]

DEFAULT_CONFIG = Path("config.toml")


class CommandError(Exception):
    """A user error with a one-line message; the command exits with status 2."""


def parse_duration_s(text: str) -> float:
    """``90``, ``90s``, ``10m``, ``2h`` or ``1h30m`` -> seconds."""
    match = re.fullmatch(
        r"\s*(?:(\d+(?:\.\d*)?)h)?\s*(?:(\d+(?:\.\d*)?)m)?\s*(?:(\d+(?:\.\d*)?)s?)?\s*", text
    )
    if not text.strip() or match is None or not any(match.groups()):
        raise argparse.ArgumentTypeError(
            f"invalid duration {text!r}: use seconds or units, e.g. 90, 90s, 10m, 2h, 1h30m"
        )
    hours, minutes, seconds = (float(g) if g else 0.0 for g in match.groups())
    return hours * 3600 + minutes * 60 + seconds


def parse_speed(text: str) -> float:
    """``max`` (as fast as possible) or a positive number of simulated seconds per second."""
    if text.strip().lower() in {"max", "inf"}:
        return math.inf
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value > 0 or math.isnan(value):
        raise argparse.ArgumentTypeError(f"invalid speed {text!r}: use 'max' or a number > 0")
    return value


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"experiment configuration (TOML; default: ./{DEFAULT_CONFIG}, "
        "else the built-in paper values)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config key, value in TOML syntax (repeatable), "
        "e.g. --set zones.beta_m=0.2",
    )


def _add_client_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--name",
        metavar="NAME",
        help="the daemon's run.name: whose rfqd/<name>/ keys to use (default: run.name)",
    )
    # The old spelling, kept working: `run --robot` is the robot's kind (sim, qutee), so a
    # client's `--robot NAME` read as the same key and was not.
    parser.add_argument("--robot", dest="old_robot_name", help=argparse.SUPPRESS)
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint of the daemon (repeatable; default: its bus.listen in the config), "
        "e.g. tcp/127.0.0.1:7447",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rfqd-rt",
        description="Reset-Free Quality-Diversity on the Qutee quadruped (simulated by default).",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = commands.add_parser(
        "run",
        help="execute controllers on the robot, reset-free",
        description="The daemon: execute controllers back to back on the robot, reset-free, "
        "printing one line per execution (descriptor, fitness, position) and publishing "
        "everything on the zenoh bus (rfqd-rt monitor shows it). Stops at the evaluation or "
        "time budget, on an operator stop or SIGINT/SIGTERM (a second signal exits at once), "
        "and after a safety stop (fall, leaving the recovery zone, stale mocap) in "
        "simulation; on hardware a safety stop halts until rfqd-rt continue.",
    )
    _add_config_arguments(run)
    # Choices come from the config's declarations (named once there); the loader checks them.
    run.add_argument(
        "--variant",
        metavar="NAME",
        help=f"algorithm (run.variant): {', '.join(choices_of(RunConfig, 'variant'))}",
    )
    run.add_argument(
        "--robot",
        metavar="KIND",
        help=f"which robot (run.robot): {', '.join(choices_of(RunConfig, 'robot'))}; "
        "qutee is the real one ([servos], [tracker])",
    )
    run.add_argument(
        "--name",
        metavar="NAME",
        help="the daemon's name on the bus, rfqd/<name>/ (run.name): what monitor, pause, "
        "continue, stop, learner and foxglove take as --name",
    )
    run.add_argument("--seed", type=int, help="seed of every random generator (run.seed)")
    run.add_argument(
        "--evaluations",
        type=int,
        metavar="N",
        help="stop after N real evaluations: executions the watchdog did not preempt "
        "(run.evaluations)",
    )
    run.add_argument(
        "--duration",
        type=parse_duration_s,
        metavar="D",
        help="stop after this much run time, e.g. 600, 10m, 2h (run.duration_s)",
    )
    run.add_argument(
        "--run-dir",
        type=Path,
        metavar="PATH",
        help="record the run here (config.toml, run.mcap, checkpoint/, metrics.csv); default: "
        "a new folder <recording.root>/<utc time>-<variant>-s<seed>",
    )
    run.add_argument(
        "--resume",
        type=Path,
        metavar="RUN_DIR",
        help="continue that run from its last checkpoint, under its recorded config; flags "
        "and --set may change budgets, pacing, bus, watchdog and recording keys (each change "
        "is printed)",
    )
    run.add_argument(
        "--log",
        choices=("text", "json"),
        default="text",
        help="text: one readable line per execution (default); json: the daemon's events "
        "(episode, archive, model, safety) as JSON lines, for log collectors",
    )
    run.add_argument(
        "--schedule",
        choices=choices_of(RunConfig, "schedule"),
        help="train while walking, or stand while training as in the paper (run.schedule)",
    )
    run.add_argument(
        "--speed",
        type=parse_speed,
        metavar="X",
        help="simulation pace: 1 as on hardware, N times faster, or max (run.speed)",
    )

    watch = commands.add_parser(
        "monitor",
        help="live view of a running daemon",
        description="Subscribe to rfqd/<robot>/** and show the daemon's mode, evaluations per "
        "hour, archive, model, pose and safety events, redrawn every second; --json prints "
        "every message as one JSON line instead. Runs until Ctrl-C.",
    )
    _add_config_arguments(watch)
    _add_client_arguments(watch)
    watch.add_argument("--json", action="store_true", help="print messages as JSON lines")
    watch.add_argument(
        "--list", action="store_true", help="print the robots whose daemons are on the bus, exit"
    )
    watch.add_argument(
        "--all", action="store_true", help="follow every robot on the bus, one line each"
    )

    for command, text in (
        ("pause", "abort the current controller, stand the robot and wait"),
        ("continue", "go on after a pause or a safety halt"),
        ("stop", "abort the current controller, stand the robot and end the run"),
    ):
        sender = commands.add_parser(command, help=text, description=f"Operator command: {text}.")
        _add_config_arguments(sender)
        _add_client_arguments(sender)
    # `continue` was `resume`, a word `run --resume` (a crashed run) also used: the old
    # command still works, unlisted.
    old_resume = commands.add_parser("resume", description="Operator command: as continue.")
    _add_config_arguments(old_resume)
    _add_client_arguments(old_resume)

    replay = commands.add_parser(
        "replay",
        help="republish a recorded run onto the bus (or print it)",
        description="Republish runs/<id>/run.mcap (and the run-<k>.mcap segments of a resumed "
        "run) onto zenoh with its original timing "
        "(divided by --speed), so rfqd-rt monitor or any subscriber sees the run again; "
        "--print dumps the messages as JSON lines instead. A recording whose writer was "
        "killed replays up to its last complete chunk.",
    )
    _add_config_arguments(replay)
    replay.add_argument("recording", type=Path, help="a run.mcap, or the run folder holding it")
    replay.add_argument(
        "--speed", type=parse_speed, default=1.0, metavar="X",
        help="1 as recorded (default), N times faster, or max",
    )  # fmt: skip
    replay.add_argument(
        "--topics", nargs="+", default=[], metavar="TOPIC",
        help="only these topics (names below rfqd/<robot>/, e.g. episode state)",
    )  # fmt: skip
    replay.add_argument("--print", action="store_true", help="print JSON lines, do not publish")

    report = commands.add_parser(
        "report",
        help="figures and a summary of recorded runs",
        description="Draw a run's archive, trace, progress, model, evaluation rate and safety "
        "timeline as PNGs into <run>/report/ with summary.txt (printed too); with --compare, "
        "overlay the runs' coverage, QD score and max fitness into one compare.png.",
    )
    report.add_argument("runs", type=Path, nargs="+", metavar="RUN_DIR", help="run folders")
    report.add_argument(
        "--compare", action="store_true", help="overlay the runs into one compare.png"
    )
    report.add_argument(
        "--out", type=Path, metavar="DIR",
        help="where to write (default: each run's report/; with --compare, the first run's)",
    )  # fmt: skip

    nav = commands.add_parser(
        "navigate",
        help="walk a run's repertoire through a maze (A* and RTE), simulated",
        description="Load the archive of RUN_DIR's checkpoint and walk the simulated Qutee "
        "through a maze: A* on the grid inflated by navigation.robot_radius_m gives the next "
        "waypoint, the controller predicted (by a GP over the archive, corrected by each "
        "action: Reset-free Trial-and-Error) to land nearest it without crossing a wall is "
        "executed. A trial ends at the goal (navigation.goal_tolerance_m), after "
        "navigation.max_actions actions, or when no controller can move. Prints each trial; "
        "writes RUN_DIR/navigation/<id>/ with results.csv, paths.png and each trial's "
        "recording.",
    )
    nav.add_argument("run", type=Path, metavar="RUN_DIR", help="a run folder with a checkpoint")
    nav.add_argument(
        "--maze", type=Path, metavar="FILE", help="maze TOML (default: the shipped one)"
    )
    nav.add_argument("--trials", type=int, default=5, metavar="N", help="trials (default 5)")
    nav.add_argument(
        "--damage", type=int, metavar="LEG", help="damage leg LEG (1-4), as --damage-kind says"
    )
    nav.add_argument(
        "--damage-kind", default="limp", metavar="KIND",
        help="limp: the leg's three servos without force (default); locked: held at their "
        "stand angles whatever they are commanded (a stuck leg)",
    )  # fmt: skip
    nav.add_argument(
        "--no-learning", action="store_true",
        help="use the archive as recorded (navigation.learning = false): no RTE updates",
    )  # fmt: skip
    nav.add_argument(
        "--controllers", type=int, metavar="N",
        help="use N controllers drawn from the archive (compare repertoires of equal size)",
    )  # fmt: skip
    nav.add_argument(
        "--speed", type=parse_speed, metavar="X", help="simulation pace (default: max)"
    )
    nav.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
        help="override a key of the run's config, e.g. --set navigation.waypoint_distance_m=0.2",
    )  # fmt: skip

    check = commands.add_parser(
        "check-hardware",
        help="ping the servos, read positions, stream a few mocap frames",
        description="Ping every servo of [servos] and print its model, firmware, hardware "
        "errors and joint angle; unless --dry-run, turn the torque on, stand the robot and "
        "turn the torque off again; then stream mocap frames from [tracker] and print their "
        "rate, tracked share, latency and the last pose. Exit status 0 when ready to run, "
        "2 with the problems listed otherwise.",
    )
    _add_config_arguments(check)
    check.add_argument("--dry-run", action="store_true", help="move nothing (torque untouched)")
    check.add_argument(
        "--frames", type=int, default=100, metavar="N", help="mocap frames to take (default 100)"
    )

    learner = commands.add_parser(
        "learner",
        help="run the learner node (training and imagination) for a daemon on the bus",
        description="The learner node on its own: trains the ensemble and runs QD in "
        "imagination for the daemon named --name, found on the bus (--connect: where the "
        'daemon listens, or a zenoh router). Start the daemon with learner.mode = "remote" '
        "(--set learner.mode=remote) so that it uses this one instead of spawning its own. "
        "The daemon's sync brings the experiment's configuration; --set may only change "
        "where the learner computes (model.device, model.threads). Runs until Ctrl-C; a "
        "daemon that loses it goes on with its last model and takes it back when it returns.",
    )
    _add_config_arguments(learner)
    _add_client_arguments(learner)
    learner.add_argument(
        "--fleet",
        metavar="NAME",
        help="serve a fleet: every robot of --robots with one model and one shared archive "
        "(published on rfqd/<NAME>/fleet/archive); each daemon runs with learner.mode=remote",
    )
    learner.add_argument(
        "--robots", nargs="+", default=[], metavar="NAME", help="the fleet's robots' run.name"
    )

    calibrate = commands.add_parser(
        "calibrate",
        help="measure the learner's cost model on this machine (printed as TOML)",
        description="Time retrainings and slices of imagination of the configured model as "
        "the learner runs them, and print the [learner] keys of the cost model "
        "(train_s_per_sample_epoch, rollout_s_per_call, rollout_s_per_candidate) as TOML, to "
        "paste into a config: in simulation every learner job then costs the simulated time "
        "this machine takes for it (times learner.compute_scale).",
    )
    _add_config_arguments(calibrate)
    calibrate.add_argument(
        "--repeats", type=int, default=5, metavar="N", help="runs of each measurement (median)"
    )

    view = commands.add_parser(
        "foxglove",
        help="serve a daemon's bus to Foxglove (a bridge process), or write the layout",
        description="A bridge on its own: subscribe to rfqd/<robot>/** of a daemon (or of "
        "rfqd-rt replay) found at --connect, on this or another machine, and serve it to "
        "Foxglove over the Foxglove WebSocket protocol ([foxglove] host and port, default "
        "ws://127.0.0.1:8765): the robot's URDF moved by its pose and joints, the zones, the "
        "trail of the last executions, the archive, safety events as a log. The daemon is not "
        "touched (it can serve the same itself: foxglove.enabled). Runs until Ctrl-C. "
        "--layout FILE writes the Foxglove layout for --name instead (import it in Foxglove: "
        "Layouts -> Import from file).",
    )
    _add_config_arguments(view)
    _add_client_arguments(view)
    view.add_argument("--host", help="address to serve on (foxglove.host)")
    view.add_argument("--port", type=int, help="TCP port to serve on, 0 for any (foxglove.port)")
    view.add_argument(
        "--layout", type=Path, metavar="FILE", help="write the layout JSON to FILE and exit"
    )

    route = commands.add_parser(
        "router",
        help="run a zenoh router for daemons, learners and monitors on several machines",
        description="zenoh's own router (router mode) on [router] listen (default "
        "tcp/127.0.0.1:7447), with [bus]'s TLS keys and [router] access_control when set. "
        "Daemons, learners, monitors and bridges then connect to it as clients: --set "
        "bus.mode=client --set 'bus.listen=[]' --set 'bus.connect=[\"tcp/HOST:7447\"]'. "
        "Runs until Ctrl-C.",
    )
    _add_config_arguments(route)
    route.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT",
        help="endpoint to listen on (repeatable; router.listen), e.g. tls/0.0.0.0:7447",
    )  # fmt: skip
    route.add_argument("--acl", metavar="FILE", help="zenoh access_control JSON5 file")

    fleet = commands.add_parser(
        "fleet",
        help="several simulated robots learning one repertoire (router, learner, N daemons)",
        description="Start a zenoh router on --listen, one fleet learner (one model of every "
        "robot's transitions, one shared archive it judges every execution into) and N "
        "simulated daemons <name>-1 .. <name>-N (seeds --seed, --seed + 1, ...), each "
        "reset-free in its own arena with its own zones, watchdog and run folder under "
        "RUN_DIR. Prints one line per robot and one for the shared archive every --every "
        "seconds, writes the shared archive's progress to RUN_DIR/fleet.csv, and stops them "
        "all on Ctrl-C (the robots stand and checkpoint first). A robot that stops does not "
        "stop the others; a learner or router that dies is started again.",
    )
    _add_config_arguments(fleet)
    fleet.add_argument("--robots", type=int, default=2, metavar="N", help="how many (default 2)")
    fleet.add_argument(
        "--name", default="fleet", metavar="NAME",
        help="the fleet's name: robots <NAME>-1..N, shared archive on rfqd/<NAME>/fleet/archive",
    )  # fmt: skip
    fleet.add_argument(
        "--listen", metavar="ENDPOINT",
        help="the router's endpoint (default: router.listen, tcp/127.0.0.1:7447)",
    )  # fmt: skip
    fleet.add_argument("--seed", type=int, default=None, help="robot i's seed is SEED + i - 1")
    fleet.add_argument("--evaluations", type=int, metavar="N", help="per robot (run.evaluations)")
    fleet.add_argument(
        "--duration", type=parse_duration_s, metavar="D",
        help="per robot, e.g. 10m (run.duration_s)",
    )  # fmt: skip
    fleet.add_argument("--speed", type=parse_speed, metavar="X", help="simulation pace (run.speed)")
    fleet.add_argument("--variant", metavar="NAME", help="run.variant (default rfqd)")
    fleet.add_argument(
        "--schedule", choices=choices_of(RunConfig, "schedule"), help="run.schedule"
    )  # fmt: skip
    fleet.add_argument(
        "--run-dir", type=Path, metavar="PATH",
        help="the fleet's folder (default: <recording.root>/<utc time>-fleet<N>)",
    )  # fmt: skip
    fleet.add_argument(
        "--resume", type=Path, metavar="RUN_DIR",
        help="continue that fleet: every robot from its checkpoint (budgets may be raised)",
    )  # fmt: skip
    fleet.add_argument(
        "--every", type=float, default=10.0, metavar="S",
        help="print the progress lines every S wall-clock seconds (default 10)",
    )  # fmt: skip

    show = commands.add_parser(
        "config",
        help="print the resolved configuration",
        description="Print the configuration after --config and --set, as TOML.",
    )
    _add_config_arguments(show)
    return parser


def load_config(path: Path | None, overrides: Sequence[str]) -> ExperimentConfig:
    """Read ``path`` (or ./config.toml, or the built-in defaults) and apply ``overrides``."""
    if path is None:
        if DEFAULT_CONFIG.is_file():
            path = DEFAULT_CONFIG
        else:
            print(f"rfqd-rt: no ./{DEFAULT_CONFIG}: using the built-in defaults", file=sys.stderr)
            return parse_config("", overrides)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise CommandError(f"cannot read config {path}: {err.strerror}") from None
    return parse_config(text, overrides, source=str(path))


def _run_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    flags = {
        "variant": "run.variant",
        "robot": "run.robot",
        "name": "run.name",
        "seed": "run.seed",
        "evaluations": "run.evaluations",
        "duration": "run.duration_s",
        "speed": "run.speed",
        "schedule": "run.schedule",
    }
    return [(key, getattr(args, a)) for a, key in flags.items() if getattr(args, a) is not None]


def _command_run(args: argparse.Namespace) -> int:
    from scheduler.daemon import run_daemon

    overrides = [*args.overrides, *_run_overrides(args)]
    resume = None
    if args.resume is not None:
        from replay.checkpoint import CheckpointError
        from scheduler.resume import plan_resume

        if args.config is not None or args.run_dir is not None:
            raise CommandError(
                "--resume continues a run under its recorded config in its own folder: "
                "drop --config/--run-dir (change keys with flags or --set)"
            )
        try:
            resume = plan_resume(args.resume, overrides)
        except (FileNotFoundError, CheckpointError) as err:
            raise CommandError(f"--resume: {err}") from None
        config = resume.config
    else:
        config = load_config(args.config, overrides)
    wall_start = time.perf_counter()
    try:
        summary = run_daemon(
            config, out=sys.stdout, log_json=args.log == "json", run_dir=args.run_dir,
            resume=resume,
        )  # fmt: skip
    except FileExistsError as err:
        raise CommandError(str(err)) from None
    wall = time.perf_counter() - wall_start
    ratio = summary.simulated_s / wall if wall > 0 else math.inf
    preempted = f" (+{summary.preempted} preempted)" if summary.preempted else ""
    if config.run.robot == "sim":
        timing = f"{summary.simulated_s:.1f} s simulated in {wall:.1f} s, {ratio:.0f}x real time"
    else:
        timing = f"{summary.simulated_s:.1f} s on the robot"
    print(f"stopped after {summary.evaluations} evaluations{preempted}: {summary.stop_reason} "
          f"({timing})")  # fmt: skip
    if summary.failure is not None:
        raise CommandError(summary.failure)
    return 0


def _daemon_name(args: argparse.Namespace) -> str | None:
    """``--name``, or the old ``--robot NAME`` with a note to stderr."""
    if args.old_robot_name is not None and args.name is None:
        print(f"rfqd-rt: note: --robot NAME is now --name NAME ({args.command})", file=sys.stderr)
        return args.old_robot_name
    return args.name


def _client(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from scheduler.tools.monitor import client_bus_config

    config = load_config(args.config, args.overrides)
    robot = _daemon_name(args) or config.run.name
    return client_bus_config(config.bus, args.connect), robot


def _command_monitor(args: argparse.Namespace) -> int:
    import asyncio

    from scheduler.tools.monitor import list_robots, monitor, monitor_all

    bus, robot = _client(args)
    if args.list:
        robots = list_robots(bus)
        print("\n".join(robots) if robots else f"no daemon on the bus at {', '.join(bus.connect)}")
        return 0
    if args.all:
        return asyncio.run(monitor_all(bus, out=sys.stdout))
    return asyncio.run(monitor(bus, robot, json_lines=args.json, out=sys.stdout))


def _command_send(args: argparse.Namespace) -> int:
    from scheduler.tools.monitor import send_command

    bus, robot = _client(args)
    # On the bus (and in recordings) the un-pause is still called "resume".
    wire = {"continue": "resume"}.get(args.command, args.command)
    try:
        send_command(bus, robot, wire)  # type: ignore[arg-type]
    except LookupError as err:
        raise CommandError(str(err)) from None
    print(f"sent {args.command} to robot {robot}")
    return 0


def _command_replay(args: argparse.Namespace) -> int:
    from scheduler.runtime.bus import open_zenoh
    from scheduler.tools.playback import (
        load_for_replay,
        missing_topics,
        print_recording,
        republish,
        topics_of,
    )

    if args.recording.is_dir():  # a run folder: every segment, in order
        from replay.run_directory import RunDirectory

        paths = RunDirectory(args.recording).segments() or [args.recording / "run.mcap"]
    else:
        paths = [args.recording]
    messages = []
    recorded: set[str] = set()
    for path in paths:
        try:
            recording, chosen = load_for_replay(path, args.topics)
        except (FileNotFoundError, ValueError) as err:
            raise CommandError(str(err)) from None
        recorded |= topics_of(recording)
        if not recording.complete:
            print(f"rfqd-rt: {path} was not finished ({recording.problem or 'no footer'}): "
                  "replaying its complete chunks", file=sys.stderr)  # fmt: skip
        messages.extend(chosen)
    missing = missing_topics(args.topics, recorded)
    if missing is not None:  # a typo replays nothing: say so rather than send nothing
        raise CommandError(missing)
    path = args.recording
    if args.print:
        print_recording(messages, sys.stdout)
        return 0
    config = load_config(args.config, args.overrides)
    with open_zenoh(config.bus) as session:
        sent = republish(session, messages, speed=args.speed)
    print(f"replayed {sent} messages from {path}")
    return 0


def _command_report(args: argparse.Namespace) -> int:
    from replay.report import write_comparison, write_report
    from replay.run_data import load_run

    try:
        runs = [load_run(path) for path in args.runs]
    except FileNotFoundError as err:
        raise CommandError(str(err)) from None
    if args.compare:
        if len(runs) < 2:
            raise CommandError("--compare needs at least two run folders")
        out = args.out if args.out is not None else runs[0].directory.report_path
        path = write_comparison(runs, out / "compare.png")
        print(f"wrote {path}")
        return 0
    if args.out is not None and len(runs) > 1:
        raise CommandError("--out takes one run (each run's report goes to its own folder)")
    for run in runs:
        written = write_report(run, args.out)
        print((written[-1]).read_text(encoding="utf-8"), end="")
        print(f"wrote {len(written)} files to {written[0].parent}")
    return 0


def _command_check_hardware(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib

    from scheduler.runtime.bus import open_zenoh
    from scheduler.tools.hardware_check import check_hardware

    config = load_config(args.config, args.overrides)
    if args.frames < 1:
        raise CommandError(f"--frames {args.frames}: must be at least 1")
    with contextlib.ExitStack() as stack:
        session = None
        if config.tracker.source == "zenoh":
            session = stack.enter_context(open_zenoh(config.bus))
        problems = asyncio.run(
            check_hardware(config, dry_run=args.dry_run, frames=args.frames, out=sys.stdout,
                           zenoh_session=session)
        )  # fmt: skip
    if problems:
        for problem in problems:
            print(f"rfqd-rt: problem: {problem}", file=sys.stderr)
        return 2
    print("hardware ready")
    return 0


def _command_navigate(args: argparse.Namespace) -> int:
    from replay.checkpoint import CheckpointError
    from rfqd_rt.maze import MazeError, load_maze
    from rfqd_rt.planning import NoPathError
    from scheduler.fleet.launch import FleetError
    from scheduler.navigation.trials import navigate

    if args.trials < 1:
        raise CommandError(f"--trials {args.trials}: must be at least 1")
    if args.damage is None and args.damage_kind != "limp":
        raise CommandError(f"--damage-kind {args.damage_kind}: needs --damage LEG (1-4)")
    overrides = [*args.overrides, ("run.speed", args.speed if args.speed else math.inf)]
    try:
        maze = load_maze(args.maze)
        results, folder = navigate(
            args.run, maze, trials=args.trials, damage_leg=args.damage,
            damage_kind=args.damage_kind, learning=False if args.no_learning else None,
            overrides=overrides, controllers=args.controllers, out=sys.stdout,
        )  # fmt: skip
    except (FileNotFoundError, CheckpointError, MazeError, NoPathError, ValueError,
            FleetError) as err:  # fmt: skip
        raise CommandError(str(err)) from None
    reached, fell = sum(r.success for r in results), sum(r.fell for r in results)
    falls = f", {fell} ended in a fall" if fell else ""
    print(f"{reached} of {len(results)} trials reached the goal{falls}; results, paths.png and "
          f"recordings in {folder}")  # fmt: skip
    return 0


def _command_learner(args: argparse.Namespace) -> int:
    from scheduler.learner.node import LOCAL_KEYS, run_learner_process

    for override in args.overrides:
        name = override.partition("=")[0].strip()
        if name not in LOCAL_KEYS:
            raise CommandError(
                f"--set {name}: a learner takes the experiment's keys from its daemon; it may "
                f"set only {', '.join(LOCAL_KEYS)}"
            )
    if (args.fleet is None) != (not args.robots):
        raise CommandError("--fleet NAME and --robots NAME... go together (a fleet's learner)")
    if args.fleet is not None:
        _check_fleet_names(args.fleet, args.robots)
    bus, robot = _client(argparse.Namespace(**{**vars(args), "overrides": []}))
    return run_learner_process(
        robot, bus, args.overrides, fleet=args.fleet, fleet_robots=args.robots
    )


def _check_fleet_names(fleet: str, robots: list[str]) -> None:
    from rfqd_rt.config_runtime import is_bus_name

    if len(set(robots)) != len(robots):
        raise CommandError(f"--robots {' '.join(robots)}: a robot is named twice")
    if fleet in robots:
        raise CommandError(f"--fleet {fleet}: also a robot's name; the fleet's keys need their own")
    for name in [fleet, *robots]:
        if not is_bus_name(name):
            raise CommandError(f"{name!r}: a name on the bus must be letters, digits, - or _")


def _command_calibrate(args: argparse.Namespace) -> int:
    from scheduler.learner.cost_timing import calibrate

    if args.repeats < 1:
        raise CommandError(f"--repeats {args.repeats}: must be at least 1")
    config = load_config(args.config, args.overrides)
    result = calibrate(config, repeats=args.repeats, out=sys.stderr)
    sys.stdout.write(result.toml(config))
    return 0


def _command_foxglove(args: argparse.Namespace) -> int:
    import asyncio

    overrides = list(args.overrides)
    if args.host is not None:
        overrides.append(f"foxglove.host={args.host}")
    if args.port is not None:
        overrides.append(f"foxglove.port={args.port}")
    bus, robot = _client(argparse.Namespace(**{**vars(args), "overrides": overrides}))
    if args.layout is not None:
        from scheduler.foxglove.layout import layout_json

        try:
            args.layout.write_text(layout_json(robot), encoding="utf-8")
        except OSError as err:
            raise CommandError(f"--layout {args.layout}: {err.strerror}") from None
        print(f"wrote the Foxglove layout of robot {robot} to {args.layout}")
        return 0
    from scheduler.foxglove.live import run_bridge

    config = load_config(args.config, overrides)
    return asyncio.run(run_bridge(bus, robot, config.foxglove, out=sys.stdout))


def _command_fleet(args: argparse.Namespace) -> int:
    import asyncio
    import datetime

    from rfqd_rt.algorithm import VARIANTS
    from scheduler.fleet.launch import FleetError, FleetPlan, run_fleet

    config = load_config(args.config, args.overrides)  # checked here, once, in one line
    if args.every <= 0:
        raise CommandError(f"--every {args.every}: must be > 0")
    variant = args.variant or config.run.variant
    if variant not in VARIANTS:
        raise CommandError(f"--variant {variant}: must be one of {', '.join(VARIANTS)}")
    if args.resume is None and not VARIANTS[variant].uses_model:
        with_model = ", ".join(n for n, v in VARIANTS.items() if v.uses_model)
        raise CommandError(
            f"--variant {variant}: a fleet shares its model and archive through its learner; "
            f"the variants with one are {with_model}"
        )
    run_args: list[str] = []
    if args.config is not None:
        run_args += ["--config", str(args.config)]
    for override in args.overrides:
        run_args += ["--set", override]
    for flag, value in (("--evaluations", args.evaluations), ("--variant", args.variant),
                        ("--schedule", args.schedule)):  # fmt: skip
        if value is not None:
            run_args += [flag, str(value)]
    if args.duration is not None:
        run_args += ["--duration", repr(args.duration)]
    if args.speed is not None:
        run_args += ["--speed", "max" if math.isinf(args.speed) else repr(args.speed)]
    try:
        if args.resume is not None:
            saved = FleetPlan.load(args.resume)
            # The budgets and pacing given now come after the saved ones: they win.
            plan = FleetPlan(
                robots=saved.robots, name=saved.name, listen=saved.listen, run_dir=saved.run_dir,
                seed=saved.seed, run_args=tuple(_resumable(saved.run_args)) + tuple(run_args),
            )  # fmt: skip
        else:
            stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
            folder = args.run_dir or Path(config.recording.root) / f"{stamp}-fleet{args.robots}"
            listen = args.listen or config.router.listen[0]
            seed = config.run.seed if args.seed is None else args.seed
            plan = FleetPlan(robots=args.robots, name=args.name, listen=listen,
                             run_dir=folder, seed=seed, run_args=tuple(run_args))  # fmt: skip
        return asyncio.run(
            run_fleet(plan, resume=args.resume is not None, every_s=args.every, out=sys.stdout)
        )
    except FleetError as err:
        raise CommandError(str(err)) from None


def _resumable(run_args: Sequence[str]) -> list[str]:
    """A fleet's saved daemon arguments that ``run --resume`` takes: budgets and pacing, not
    ``--variant``, ``--schedule``, ``--config`` or ``--set`` (the recorded config fixes them)."""
    kept, skip = [], False
    for arg in run_args:
        if skip:
            skip = False
        elif arg in ("--variant", "--config", "--schedule", "--set"):
            skip = True
        else:
            kept.append(arg)
    return kept


def _command_router(args: argparse.Namespace) -> int:
    import asyncio
    import json

    from scheduler.fleet.router import run_router

    overrides = list(args.overrides)
    if args.listen:
        overrides.append(f"router.listen={json.dumps(args.listen)}")
    if args.acl is not None:
        overrides.append(f"router.access_control={json.dumps(args.acl)}")
    config = load_config(args.config, overrides)
    return asyncio.run(run_router(config.bus, config.router, out=sys.stdout))


def _command_config(args: argparse.Namespace) -> int:
    config = load_config(args.config, args.overrides)
    sys.stdout.write(tomli_w.dumps(config_to_mapping(config)))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    commands = {
        "run": _command_run,
        "monitor": _command_monitor,
        "pause": _command_send,
        "continue": _command_send,
        "resume": _command_send,
        "stop": _command_send,
        "replay": _command_replay,
        "report": _command_report,
        "check-hardware": _command_check_hardware,
        "navigate": _command_navigate,
        "config": _command_config,
        "learner": _command_learner,
        "calibrate": _command_calibrate,
        "foxglove": _command_foxglove,
        "router": _command_router,
        "fleet": _command_fleet,
    }
    try:
        return commands[args.command](args)
    except (ConfigError, CommandError, BusError, DriverError) as err:
        print(f"rfqd-rt: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rfqd-rt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
