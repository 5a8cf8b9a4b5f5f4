"""``rfqd-rt fleet``: several simulated robots learning one repertoire, in one command.

It starts, as processes of their own, what a lab would run on several machines
(README, "A fleet learning one repertoire"):

- a zenoh **router** (``rfqd-rt router``) on ``--listen``;
- one **fleet learner** (``rfqd-rt learner --fleet NAME --robots ...``): one model trained
  on every robot's transitions, one imagined archive, and the *shared* real archive, which
  it owns and judges every robot's executions into, in the order their tells arrive;
- N **daemons** (``rfqd-rt run``, ``learner.mode = "remote"``), robot ``<fleet>-<i>``, each
  reset-free in its own simulated arena with its own zones, watchdog, run folder, MCAP and
  checkpoint, and seed ``run.seed + i - 1``.

Every process is a client of the router. The command prints one progress line per robot
and one for the shared archive, writes the shared archive's progress to ``fleet.csv`` (one
row per judged execution), and stops everything on Ctrl-C (the daemons first, so that each
stands its robot and checkpoints). A robot that stops (fall, zone exit, fault, budget)
does not stop the others; a learner or router that dies is started again (up to
:data:`_MAX_RESTARTS` times each), and the daemons sync the new learner or reconnect.

Folder: ``RUN_DIR/fleet.json`` (what was started, for ``--resume``), ``RUN_DIR/fleet.csv``,
``RUN_DIR/<robot>/`` (each an ordinary run folder: ``rfqd-rt report`` and ``run --resume``
work on it) and ``RUN_DIR/logs/`` (each process's output). ``rfqd-rt fleet --resume
RUN_DIR`` continues every robot from its checkpoint; the new learner's shared archive is
rebuilt from the robots' archives as they sync.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TextIO

from rfqd_rt.config import BusConfig
from rfqd_rt.config_runtime import is_bus_name
from scheduler.protocol import learner as proto
from scheduler.protocol.auth import write_key
from scheduler.tools.monitor import FleetView, following_every_robot

__all__ = ["FleetError", "FleetPlan", "run_fleet"]

CLI = (sys.executable, "-m", "scheduler.cli")
PLAN_FILE = "fleet.json"
CSV_FILE = "fleet.csv"
_CSV_FIELDS = (
    "wall_s", "robot", "episode", "robot_time_s", "evaluations", "size", "coverage", "qd_score",
    "max_fitness",
)  # fmt: skip
_MAX_RESTARTS = 3
_STOP_WAIT_S = 60.0  # a daemon stands its robot and checkpoints before it exits


class FleetError(RuntimeError):
    """A fleet that cannot start (bad plan, folder in use): one line for the user."""


@dataclass(frozen=True)
class FleetPlan:
    """What ``rfqd-rt fleet`` starts (kept in ``fleet.json`` for ``--resume``).

    Args:
        robots: how many simulated robots (1 to 16).
        name: the fleet's name: robots are ``<name>-1`` .. ``<name>-N``, the shared archive
            is published on ``rfqd/<name>/fleet/archive``.
        listen: the router's endpoint (every process connects there).
        run_dir: the fleet's folder.
        seed: robot ``i`` runs with seed ``seed + i - 1``.
        run_args: further ``rfqd-rt run`` arguments for every daemon (budget, speed,
            variant, schedule, ``--config``, ``--set``).
    """

    robots: int
    name: str
    listen: str
    run_dir: Path
    seed: int = 0
    run_args: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not 1 <= self.robots <= 16:
            raise FleetError(f"--robots {self.robots}: must be 1 to 16")
        if not is_bus_name(self.name):
            raise FleetError(f"--name {self.name!r}: must be letters, digits, - or _")
        if not self.listen.startswith("tcp/") or self.listen.endswith(":0"):
            raise FleetError(f"--listen {self.listen}: must be a tcp/<host>:<port> endpoint")

    @property
    def robot_names(self) -> list[str]:
        return [f"{self.name}-{i}" for i in range(1, self.robots + 1)]

    def save(self) -> None:
        data = {**asdict(self), "run_dir": str(self.run_dir), "run_args": list(self.run_args)}
        (self.run_dir / PLAN_FILE).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, run_dir: Path) -> FleetPlan:
        path = run_dir / PLAN_FILE
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            return cls(
                robots=int(data["robots"]), name=str(data["name"]), listen=str(data["listen"]),
                run_dir=run_dir, seed=int(data["seed"]), run_args=tuple(data["run_args"]),
            )  # fmt: skip
        except FileNotFoundError:
            why = f"no {PLAN_FILE} there (not a fleet's folder)"
            raise FleetError(f"--resume {run_dir}: {why}") from None
        except (ValueError, KeyError, TypeError) as err:
            raise FleetError(f"--resume {run_dir}: {PLAN_FILE} is not readable: {err}") from None


@dataclass
class _Process:
    role: str  # router, learner, or a robot's name
    argv: list[str]
    log: Path
    popen: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    reported: bool = False

    def start(self) -> None:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with self.log.open("ab") as log:
            # A session of its own: the terminal's Ctrl-C reaches the fleet command only,
            # which stops the daemons first and the learner and router after them.
            self.popen = subprocess.Popen(
                self.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True,
            )  # fmt: skip

    @property
    def exit_code(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def signal(self, signum: int) -> None:
        if self.popen is not None and self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(signum)

    def wait(self, timeout_s: float) -> None:
        if self.popen is None:
            return
        try:
            self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(10)


def _processes(plan: FleetPlan, *, resume: bool) -> list[_Process]:
    logs = plan.run_dir / "logs"
    client = [
        "--set", "bus.mode=client", "--set", "bus.listen=[]",
        "--set", f"bus.connect={json.dumps([plan.listen])}",
    ]  # fmt: skip
    router = _Process("router", [*CLI, "router", "--listen", plan.listen], logs / "router.log")
    # The fleet learner's results are signed with a key its daemons share (from a file of
    # the fleet's folder, readable by its owner only; kept for a resume).
    key_file = plan.run_dir / "learner.key"
    if not key_file.exists():
        plan.run_dir.mkdir(parents=True, exist_ok=True)
        write_key(key_file)
    learner = _Process(
        "learner",
        [*CLI, "learner", "--connect", plan.listen, "--fleet", plan.name,
         "--robots", *plan.robot_names, "--key-file", str(key_file)],
        logs / "learner.log",
    )  # fmt: skip
    daemons = []
    for i, robot in enumerate(plan.robot_names):
        folder = plan.run_dir / robot
        where = ["--resume", str(folder)] if resume else ["--run-dir", str(folder)]
        argv = [
            *CLI, "run", *client, "--set", "learner.mode=remote", "--name", robot,
            "--set", f"learner.key_file={json.dumps(str(key_file))}",
            *(() if resume else ("--seed", str(plan.seed + i))), *where, *plan.run_args,
        ]  # fmt: skip
        daemons.append(_Process(robot, argv, logs / f"{robot}.log"))
    return [router, learner, *daemons]


class FleetProgress:
    """The fleet as the command shows it: each robot's latest ``/status`` and ``/archive``
    and the shared archive's latest ``fleet/archive`` (written to ``fleet.csv`` too)."""

    def __init__(self, plan: FleetPlan, csv_out: TextIO | None = None) -> None:
        self.plan = plan
        self.view = FleetView((plan.listen,))  # what it has heard, as the monitor reads it
        self.ended: dict[str, str] = {}
        self.started_wall = time.monotonic()
        self._csv = csv.writer(csv_out) if csv_out is not None else None
        self._csv_file = csv_out

    @property
    def shared(self) -> proto.FleetArchiveMessage | None:
        return self.view.shared.get(self.plan.name)

    def update(self, key: str, payload: bytes) -> None:
        before = self.shared
        self.view.update(key, payload)  # unreadable payloads are counted there, not raised
        if self.shared is not before and self.shared is not None:
            self._write_row(self.shared)

    def _write_row(self, m: proto.FleetArchiveMessage) -> None:
        if self._csv is not None:
            self._csv.writerow([
                f"{time.monotonic() - self.started_wall:.3f}", m.robot, m.episode,
                "" if m.robot_time_s is None else f"{m.robot_time_s:.3f}", m.evaluations,
                m.size, f"{m.coverage:.6f}", f"{m.qd_score:.6f}",
                "" if m.max_fitness is None else f"{m.max_fitness:.6f}",
            ])  # fmt: skip
            assert self._csv_file is not None
            self._csv_file.flush()

    def render(self) -> str:
        wall = time.monotonic() - self.started_wall
        lines = [f"fleet {self.plan.name}: {self.plan.robots} robots, {wall:.0f} s"]
        for robot in self.plan.robot_names:
            s, a = self.view.status.get(robot), self.view.archive.get(robot)
            line = f"  {robot:12s}"
            if s is None:
                line += " starting"
            else:
                line += (
                    f" {s.mode:9s} {s.evaluations:5d} evaluations  t {s.uptime_s:7.0f} s  "
                    f"learner {s.learner:8s} falls {s.falls}  zone exits {s.zone_exits}"
                )
            if a is not None:
                line += f"  own archive {a.size}"
            if robot in self.ended:
                line += f"  [{self.ended[robot]}]"
            lines.append(line)
        m = self.shared
        if m is None:
            lines.append("  shared archive: nothing judged yet")
        else:
            lines.append(
                f"  shared archive: {m.evaluations} evaluations, {m.size} elites, coverage "
                f"{100 * m.coverage:.1f}%, QD score {m.qd_score:.1f}"
            )
        return "\n".join(lines)


async def run_fleet(
    plan: FleetPlan,
    *,
    resume: bool = False,
    every_s: float = 10.0,
    out: TextIO,
) -> int:
    """Start the fleet of ``plan``, show its progress every ``every_s`` s until every daemon
    has ended (or SIGINT/SIGTERM), then stop the learner and the router.

    Returns:
        0 when every daemon exited 0, else 1.

    Raises:
        FleetError: the folder is another fleet's (without ``resume``) or not one (with it).
    """
    from scheduler.runtime.bus import open_zenoh

    if resume:
        missing = [r for r in plan.robot_names if not (plan.run_dir / r).is_dir()]
        if missing:
            raise FleetError(f"--resume {plan.run_dir}: no run folder for {', '.join(missing)}")
    else:
        if (plan.run_dir / PLAN_FILE).exists():
            raise FleetError(
                f"--run-dir {plan.run_dir}: already a fleet's folder (continue it with "
                f"rfqd-rt fleet --resume {plan.run_dir}, or choose another)"
            )
        plan.run_dir.mkdir(parents=True, exist_ok=True)
        plan.save()
    processes = _processes(plan, resume=resume)
    router, learner, daemons = processes[0], processes[1], processes[2:]
    loop = asyncio.get_running_loop()
    stopping = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stopping.set)
    csv_path = plan.run_dir / CSV_FILE
    new_csv = not csv_path.exists()
    print(f"fleet {plan.name}: router on {plan.listen}, learner, robots "
          f"{', '.join(plan.robot_names)}; folder {plan.run_dir} (Ctrl-C stops them all)",
          file=out, flush=True)  # fmt: skip
    with csv_path.open("a", newline="", encoding="utf-8") as csv_file:
        if new_csv:
            csv.writer(csv_file).writerow(_CSV_FIELDS)
        progress = FleetProgress(plan, csv_file)
        bus = BusConfig(mode="client", listen=(), connect=(plan.listen,))
        try:
            router.start()
            await loop.run_in_executor(None, _wait_for_router, plan.listen, router)
            learner.start()
            for daemon in daemons:
                daemon.start()
            with open_zenoh(bus) as session, following_every_robot(session, progress.update):
                await _supervise(progress, router, learner, daemons, stopping, every_s, out)
        finally:
            await loop.run_in_executor(None, _stop_all, daemons, learner, router)
            for signum in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(signum)
    print(progress.render(), file=out, flush=True)
    codes = {d.role: d.exit_code for d in daemons}
    for robot, code in codes.items():
        if code != 0:
            print(f"fleet {plan.name}: {robot} exited {code} (see {daemons[0].log.parent})",
                  file=out, flush=True)  # fmt: skip
    print(f"fleet {plan.name}: shared archive progress in {csv_path}", file=out, flush=True)
    return 0 if all(code == 0 for code in codes.values()) else 1


async def _supervise(
    progress: FleetProgress,
    router: _Process,
    learner: _Process,
    daemons: list[_Process],
    stopping: asyncio.Event,
    every_s: float,
    out: TextIO,
) -> None:
    next_print = time.monotonic() + every_s
    while not stopping.is_set():
        for daemon in daemons:
            code = daemon.exit_code
            if code is not None and not daemon.reported:
                daemon.reported = True
                progress.ended[daemon.role] = f"exited {code}"
                print(f"fleet: {daemon.role} ended (exit {code}); the others go on",
                      file=out, flush=True)  # fmt: skip
        if all(d.reported for d in daemons):
            return
        for service in (router, learner):
            code = service.exit_code
            if code is None:
                continue
            if service.restarts >= _MAX_RESTARTS:
                print(f"fleet: the {service.role} exited {code} {service.restarts + 1} times: "
                      f"stopping the fleet (see {service.log})", file=out, flush=True)  # fmt: skip
                return
            service.restarts += 1
            print(f"fleet: the {service.role} exited {code}: starting it again "
                  f"({service.restarts} of {_MAX_RESTARTS})", file=out, flush=True)  # fmt: skip
            service.start()
        if time.monotonic() >= next_print:
            print(progress.render(), file=out, flush=True)
            next_print = time.monotonic() + every_s
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stopping.wait(), 0.2)
    print("fleet: stopping the robots (each stands and checkpoints), then the learner and "
          "the router", file=out, flush=True)  # fmt: skip


def _wait_for_router(endpoint: str, router: _Process, timeout_s: float = 20.0) -> None:
    """Until the router accepts connections (every other process is its client)."""
    import socket

    host, _, port = endpoint.removeprefix("tcp/").rpartition(":")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if router.exit_code is not None:
            raise FleetError(f"the router on {endpoint} exited {router.exit_code} at start "
                             f"(port in use? see {router.log})")  # fmt: skip
        with (
            contextlib.suppress(OSError),
            socket.create_connection((host.strip("[]"), int(port)), 0.5),
        ):
            return
        time.sleep(0.05)  # a process starting on real sockets: a bounded wall-clock wait
    raise FleetError(f"the router on {endpoint} did not come up within {timeout_s:.0f} s "
                     f"(see {router.log})")  # fmt: skip


def _stop_all(daemons: list[_Process], learner: _Process, router: _Process) -> None:
    for daemon in daemons:
        daemon.signal(signal.SIGINT)
    deadline = time.monotonic() + _STOP_WAIT_S
    for daemon in daemons:
        daemon.wait(max(1.0, deadline - time.monotonic()))
    for service in (learner, router):
        service.signal(signal.SIGTERM)
    for service in (learner, router):
        service.wait(10.0)
