"""The paper's experiment (its section 4) in simulation: variants x seeds, 2 h each, then mazes.

Each *cell* is one variant and one seed, run as a user runs it::

    rfqd-rt run --variant V [--schedule S] --duration 2h --speed max --seed K
                --run-dir OUT/runs/<cell> --set learner.compute_scale=X

until the time budget, or until the robot leaves the recovery zone or falls (a simulated
run stops at a safety stop). The learner's compute is charged on the simulated clock, so a
cell is the same at any speed and any load. Then every final repertoire walks each maze
(``--mazes``, default the three shipped ones) ``--trials`` times (success within
``navigation.goal_tolerance_m``, failure after ``navigation.max_actions`` actions), and the
RF-QD repertoires once more on the default maze with leg ``--damage`` damaged as each of
``--damage-kinds`` says (default both: ``limp``, its servos without force, and ``locked``,
held at their stand angles; ``rfqd-rt navigate --damage-kind``), RTE on.
A ``random-recovery`` cell (random controllers, walked back by the archive's) runs as many
real evaluations as its seed's ``rfqd-sequential`` cell (:data:`MATCHED`; another with
``--random-matches``, e.g. ``rfqd-concurrent``), once that is done: the random-controller
repertoire RF-QD's is compared with on the mazes.

Cells run ``--jobs`` at a time (default: one per two cores, as an RF-QD cell is a daemon and
a learner); each start, each finish and, every ``--progress-s`` seconds, every running
cell's last execution are printed. The state is ``OUT/cells.json``: run again with the same
``--out`` and finished cells are kept, a cell cut short (Ctrl-C, a crash) continues from its
last checkpoint (``run --resume``), navigation already done is not redone. A Ctrl-C (or
SIGTERM) stops the table: each running cell gets one SIGINT and checkpoints, no other cell
starts, and it exits with 130. At the end it
prints the table (also ``OUT/paper.md``) with the paper's numbers where the paper gives
them, and writes the figures into ``OUT/``: ``progress.png`` (QD score, coverage and max
fitness against evaluations and against time, every cell overlaid), ``navigation.png``
(success and actions per maze) and each cell's own report (``OUT/runs/<cell>/report/``,
``archive.png`` among them).

    python -m bench.harnesses.paper [--out runs/paper] [--seeds 4] [--hours 2] [--jobs N]
        [--variants rfqd-sequential rfqd-concurrent no-da no-recovery map-elites
                    random-recovery]
        [--compute-scale 2.0] [--trials 5] [--set SECTION.KEY=VALUE] [--only-seeds S ...]
        [--random-matches VARIANT] [--table-only]

``learner.compute_scale`` should make sequential RF-QD stand for its training as the
paper's robot did (duty cycle about 0.42, 600 executions in 2 h): the table prints each
variant's duty cycle (the share of run time spent executing); scale up if sequential
RF-QD's is above 0.42. The default, 2.0, is measured for 2 h at today's defaults: sequential
RF-QD's duty cycle 0.42, 0.40, 0.42 and 0.42 in seeds 0-3 (555, 544, 605 and 590
evaluations, 2026-12-21; seed 0 fell at 1.94 h, a start too fast for the watchdog, which
since has a fast tier, ``watchdog.tip_fast_horizon_s``; with it the four seeds ran again:
duty cycle 0.43, 0.40, 0.41 and 0.42, 570, 534, 577 and 598 evaluations, no fall).
Until then it was 2.95, fitted the same way before the mirror images
(``model.mirror_augment``, on since 2026-12-18) doubled every retraining's transitions; at
2.95 today's sequential RF-QD stands too long (0.32-0.35 in seeds 0-3). The scale is the
robot computer's speed against this machine's modelled costs, so it is fitted to the
method as it runs, as the paper's 0.42 was measured on the paper's. It prints
the share of run time spent executing recovery controllers too (the issue's target for
RF-QD: at most 20 % over the 2 h).

(~650 lines, one script: the cells and their runner, the resumable state, the table and
the figures, each a few functions; nothing here is imported by the packages.)
"""

# Long module: the cells, their runner, the resumable state and the table of one script.

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import csv
import fcntl
import json
import math
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from bench.common import CLI, ROOT
from rfqd_rt.config import ConfigError, parse_config
from scheduler.navigation.trials import DAMAGE_KINDS

MAZES = ROOT / "rfqd_rt" / "mazes"

# name -> run flags. The paper's variants, both schedules of RF-QD, and random controllers.
VARIANTS: dict[str, list[str]] = {
    "rfqd-sequential": ["--variant", "rfqd", "--schedule", "sequential"],
    "rfqd-concurrent": ["--variant", "rfqd", "--schedule", "concurrent"],
    "no-da": ["--variant", "no-da"],
    "no-recovery": ["--variant", "no-recovery"],
    "map-elites": ["--variant", "map-elites"],
    "random": ["--variant", "random"],
    "random-recovery": ["--variant", "random-recovery"],
}
DEFAULT_VARIANTS = [
    "rfqd-sequential", "rfqd-concurrent", "no-da", "no-recovery", "map-elites", "random-recovery"
]  # fmt: skip
# A variant that runs as many real evaluations as another's cell of the same seed, started
# once that cell is done: the issue's "random-controller archive built from the same number
# of real evaluations" that RF-QD's repertoire is compared with on the mazes.
MATCHED = {"random-recovery": "rfqd-sequential"}
RFQD = ("rfqd-sequential", "rfqd-concurrent")
QD_AT = (50, 100, 200, 400, 600, 1000, 1400)  # real evaluations at which the QD score is read
# What the paper reports (DESIGN.md section 1, the issue): evaluations in 2 h, sequential
# RF-QD's duty cycle, and that its recovery variants never left the zone. Empty where it
# gives no number.
PAPER = {
    "rfqd-sequential": {"executions": "~600", "zone exits": "0", "duty cycle": "0.42"},
    "no-da": {"executions": "~1400", "zone exits": "0"},
}
# A run that ended for one of these was interrupted, not finished: it is continued next time.
# "SIGINT received" is a cell's daemon stopped by a signal of its own (a kill -INT of that
# process, not a Ctrl-C of this one); it used to count as a finished 2-hour cell.
_INTERRUPTED = re.compile(r"stop requested|stopped by the operator|SIG[A-Z]+ received")


def interrupted(stop_reason: str) -> bool:
    """Whether a run that stopped for ``stop_reason`` was cut short (continue it), not done."""
    return _INTERRUPTED.fullmatch(stop_reason) is not None


_STOPPED = re.compile(r"^stopped after (\d+) evaluations(?: \(\+(\d+) preempted\))?: (.*) \(")
_EVAL = re.compile(r"^eval\s+(\d+)")


@dataclass(frozen=True)
class Cell:
    variant: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.variant}-s{self.seed}"


class State:
    """``OUT/cells.json``: what is done, read and written by one thread at a time."""

    def __init__(self, path: Path) -> None:
        """Read ``path`` if it is there (an empty table if not).

        Raises:
            ValueError: ``path`` is there but is not a table's state (one line naming it).
        """
        self.path = path
        self._lock = threading.Lock()
        self.data: dict[str, dict] = {}
        if path.exists():
            try:
                data = json.loads(path.read_text())
            except (UnicodeDecodeError, json.JSONDecodeError) as err:
                raise ValueError(f"{path} is not a table's state ({err}): move it away, or "
                                 "give another --out") from None  # fmt: skip
            if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
                raise ValueError(f"{path} is not a table's state (an object of cells): move "
                                 "it away, or give another --out")  # fmt: skip
            self.data = data

    def get(self, name: str) -> dict:
        with self._lock:
            return dict(self.data.get(name, {}))

    def update(self, name: str, **values: object) -> None:
        with self._lock:
            self.data.setdefault(name, {}).update(values)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.data, indent=1, sort_keys=True))
            tmp.replace(self.path)  # a Ctrl-C never leaves half a file


_EVALS_AND_QD = re.compile(r"\|\s+evals (\d+)\b.*?\bQD score (-?[\d.]+)")


def last_run_time_s(run_dir: Path) -> float | None:
    """The simulated run time of a run's latest ``metrics.csv`` row (None: no row yet).

    Reads the header and the file's last few kilobytes only: called every progress period
    on a file that grows for hours."""
    path = run_dir / "metrics.csv"
    try:
        with path.open("rb") as f:
            header = f.readline().decode().strip().split(",")
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return None
    if "run_time_s" not in header or len(lines) < 2:
        return None
    row = lines[-1].split(",")  # the header's own line is never the last once rows exist
    column = header.index("run_time_s")
    try:
        return float(row[column]) if len(row) == len(header) else None
    except ValueError:
        return None


class Progress:
    """Every running cell's progress, printed every ``period_s``: its simulated time against
    the budget, evaluations and QD score, and the wall time left at its pace (from its run's
    ``metrics.csv`` under ``runs_dir``); without a row yet, its last execution line.

    Args:
        period_s: wall seconds between two prints.
        total: cells this call runs.
        runs_dir: where the cells' run folders are (None: execution lines only).
        budget_s: a cell's simulated time budget (``--hours``).
    """

    def __init__(
        self, period_s: float, total: int, runs_dir: Path | None = None, budget_s: float = 0.0
    ) -> None:
        self.period_s, self.total = period_s, total
        self.runs_dir, self.budget_s = runs_dir, budget_s
        self.done = 0
        self.running: dict[str, str] = {}
        self._first: dict[str, tuple[float, float]] = {}  # (wall, simulated) first seen
        self._lock = threading.Lock()
        self._last = time.monotonic()

    def summary(self, name: str, line: str, now_wall_s: float) -> str:
        """One cell's progress line (see the class)."""
        run_s = None if self.runs_dir is None else last_run_time_s(self.runs_dir / name)
        found = _EVALS_AND_QD.search(line)
        if run_s is None or found is None or not self.budget_s > 0:
            return line[:110]
        wall0, run0 = self._first.setdefault(name, (now_wall_s, run_s))
        text = (f"{run_s / 3600:.2f} h of {self.budget_s / 3600:g} h simulated "
                f"({100 * run_s / self.budget_s:.0f} %), {found.group(1)} evaluations, "
                f"QD score {found.group(2)}")  # fmt: skip
        pace = (run_s - run0) / (now_wall_s - wall0) if now_wall_s - wall0 >= 60 else 0.0
        if pace > 0:  # simulated seconds per wall second, since this call first saw it
            left_min = max(0.0, self.budget_s - run_s) / pace / 60
            budget_h = self.budget_s / 3600
            text += f"; {pace:.2f}x real time, about {left_min:.0f} min to its {budget_h:g} h"
        return text

    def say(self, text: str) -> None:
        with self._lock:
            print(f"[{self.done}/{self.total}] {text}", flush=True)

    def seen(self, name: str, line: str) -> None:
        with self._lock:
            self.running[name] = line
            if time.monotonic() - self._last < self.period_s:
                return
            self._last = time.monotonic()
            for cell, last in sorted(self.running.items()):
                summary = self.summary(cell, last, self._last)
                print(f"[{self.done}/{self.total}]   {cell}: {summary}", flush=True)

    def finished(self, name: str, text: str) -> None:
        with self._lock:
            self.running.pop(name, None)
            self.done += 1
            print(f"[{self.done}/{self.total}] {name}: {text}", flush=True)


class Stopping:
    """A Ctrl-C (or SIGTERM) of the table: no cell starts after it, and every running cell's
    process gets one SIGINT, so it stops as an operator stop does (it checkpoints; the next
    call continues it). The cells run in their own process groups, so a terminal's Ctrl-C
    reaches them once, through here: a second signal would make a daemon exit at once. A
    second Ctrl-C of the table is forwarded too (the cells exit at once)."""

    def __init__(self) -> None:
        # Reentrant: the handler runs in the main thread, which must not wait on itself.
        self._lock = threading.RLock()
        self._requested = False
        self._running: set[subprocess.Popen] = set()

    def requested(self) -> bool:
        with self._lock:
            return self._requested

    def request(self, signum: int = signal.SIGINT, frame: object = None) -> None:
        """A signal handler: stop the table (the arguments are the handler's, unused)."""
        with self._lock:
            self._requested = True
            running = list(self._running)
        for process in running:
            process.send_signal(signal.SIGINT)

    def started(self, process: subprocess.Popen) -> None:
        with self._lock:
            self._running.add(process)
            late = self._requested
        if late:  # started as the stop came: it stops too
            process.send_signal(signal.SIGINT)

    def ended(self, process: subprocess.Popen) -> None:
        with self._lock:
            self._running.discard(process)


def _stream(argv: list[str], log: Path, on_line, stopping: Stopping) -> tuple[int, list[str]]:  # type: ignore[no-untyped-def]
    """Run ``argv`` in its own process group, its output appended to ``log``; returns its
    exit code and last lines. ``stopping`` forwards a stop of the table to it."""
    tail: list[str] = []
    with log.open("a", encoding="utf-8") as sink:
        process = subprocess.Popen(
            argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            bufsize=1, env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True,
        )  # fmt: skip
        stopping.started(process)
        try:
            assert process.stdout is not None
            for line in process.stdout:
                sink.write(line)
                tail = [*tail[-20:], line.rstrip("\n")]
                on_line(line.rstrip("\n"))
            return process.wait(), tail
        finally:
            stopping.ended(process)


def matched_variants(args: argparse.Namespace) -> dict[str, str]:
    """Which variant's cell each matched variant's cell runs as many evaluations as:
    :data:`MATCHED`, with ``--random-matches`` for ``random-recovery`` if given."""
    matches = args.random_matches
    return MATCHED if matches is None else {**MATCHED, "random-recovery": matches}


def reference_cell(cell: Cell, args: argparse.Namespace) -> Cell | None:
    """The cell whose evaluations ``cell`` matches (:func:`matched_variants`), if any."""
    variant = matched_variants(args).get(cell.variant)
    return None if variant is None else Cell(variant, cell.seed)


def run_cell(
    cell: Cell, args: argparse.Namespace, state: State, progress: Progress,
    stopping: Stopping, reference: concurrent.futures.Future | None = None,
) -> None:  # fmt: skip
    """The cell's run (or what is left of it), then its navigation trials; a matched cell
    first waits for ``reference``, its reference cell's future (None: nothing to wait for).
    Nothing starts once ``stopping`` is requested."""
    if stopping.requested():
        progress.finished(cell.name, "not started: the table was stopped")
        return
    run_dir = args.out / "runs" / cell.name
    log = args.out / "logs" / f"{cell.name}.log"
    if not state.get(cell.name).get("run"):
        common = ["--duration", f"{args.hours}h", "--speed", "max",
                  "--set", 'bus.listen=["tcp/127.0.0.1:0"]']  # fmt: skip
        matched = reference_cell(cell, args)
        if matched is not None:
            if reference is not None:
                reference.result()
            if not state.get(matched.name).get("run"):
                progress.finished(cell.name, f"not run: it runs as many evaluations as "
                                  f"{matched.name}, which has not finished")  # fmt: skip
                return
            evaluations = cell_figures(args.out / "runs" / matched.name)["evaluations"]
            common += ["--evaluations", str(max(1, evaluations))]
        if (run_dir / "checkpoint").exists():
            progress.say(f"{cell.name}: continuing from its checkpoint")
            argv = [*CLI, "run", "--resume", str(run_dir), *common]
        else:
            if run_dir.exists():  # started but never checkpointed: nothing worth keeping
                shutil.rmtree(run_dir)
            progress.say(f"{cell.name}: starting")
            argv = [*CLI, "run", *VARIANTS[cell.variant], "--seed", str(cell.seed),
                    "--run-dir", str(run_dir), *common,
                    "--set", f"learner.compute_scale={args.compute_scale}",
                    *(f for kv in args.run_set for f in ("--set", kv))]  # fmt: skip
            state.update(cell.name, set=args.run_set, compute_scale=args.compute_scale,
                         hours=args.hours)  # fmt: skip
            if matched is not None:
                state.update(cell.name, matches=matched.variant)
        started = time.monotonic()
        code, tail = _stream(argv, log, lambda line: progress.seen(cell.name, line)
                             if _EVAL.match(line) else None, stopping)  # fmt: skip
        stopped = next((m for m in map(_STOPPED.match, reversed(tail)) if m), None)
        if stopped is not None and interrupted(stopped.group(3)):
            progress.finished(cell.name, f"interrupted ({stopped.group(3)}): run again to go on")
            return
        if code != 0 or stopped is None:
            progress.finished(cell.name, f"FAILED (exit {code}); see {log}")
            state.update(cell.name, failed=f"exit {code}: {tail[-1] if tail else ''}")
            return
        finished = {"stop_reason": stopped.group(3), "wall_s": time.monotonic() - started}
        state.update(cell.name, run=finished, failed=None)
    navigation = state.get(cell.name).get("navigation", {})
    done = navigation_done(state.get(cell.name))
    for case, flags in navigation_cases(cell, args):
        if case in done:
            continue
        if stopping.requested():
            progress.finished(cell.name, "navigation not finished: the table was stopped")
            return
        lines: list[str] = []
        code, tail = _stream([*CLI, "navigate", str(run_dir), *flags], log, lines.append,
                             stopping)  # fmt: skip
        if stopping.requested():  # cut short by the stop: not a result, redone next time
            progress.finished(cell.name, "navigation not finished: the table was stopped")
            return
        folder = re.search(r"recordings in (.+)$", tail[-1]) if tail else None
        if code != 0 or folder is None:
            navigation[case] = {"error": tail[-1] if tail else f"exit {code}"}
        else:
            navigation[case] = read_navigation(Path(folder.group(1)) / "results.csv")
        state.update(cell.name, navigation=navigation)
    progress.finished(cell.name, state.get(cell.name)["run"]["stop_reason"])


def navigation_cases(cell: Cell, args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    trials = [
        "--trials",
        str(args.trials),
        *(f for kv in args.navigation_set for f in ("--set", kv)),
    ]
    cases = [(maze.stem, ["--maze", str(maze), *trials]) for maze in args.mazes]
    if cell.variant in RFQD and args.damage:
        for kind in args.damage_kinds:
            # "damaged leg N" alone is the limp leg: the case's name in tables before kinds.
            name = f"damaged leg {args.damage}" + ("" if kind == "limp" else f" ({kind})")
            flags = ["--damage", str(args.damage), "--damage-kind", kind, *trials]
            cases.append((name, flags))
    return cases


def read_navigation(path: Path) -> dict:
    with path.open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return {
        "trials": len(rows),
        "successes": sum(r["success"] in ("1", "True", "true") for r in rows),
        "actions": [int(r["actions"]) for r in rows],
        "falls": sum(r.get("fell") == "1" for r in rows),  # no column before 2026-12-20
    }


# -- the table --------------------------------------------------------------------------------


def _count_per_hour(count: float, hours: float) -> str:
    """``count`` and its rate per hour of robot time, e.g. ``2 (10.00/h)``."""
    return f"{count:.0f} ({count / hours:.2f}/h)" if hours > 0 else f"{count:.0f}"


def _median_range(values: list[float], fmt: str = "{:.0f}") -> str:
    if not values:
        return "-"
    med = fmt.format(statistics.median(values))
    return (
        med if len(values) == 1 else f"{med} ({fmt.format(min(values))}-{fmt.format(max(values))})"
    )


def _spread_ratios(picks: list[dict]) -> str:
    """Error / predictive spread over the cells whose picks carry the spread (a recording
    from before ``predicted_std_m`` was published has none: NaN, left out)."""
    values = [p.get("error_per_predictive_spread", math.nan) for p in picks]
    return _median_range([v for v in values if math.isfinite(v)], "{:.2f}")


def cell_figures(run_dir: Path) -> dict:
    """What the table reads off one finished run (its metrics, recording and checkpoint)."""
    import numpy as np

    from replay.prediction_accuracy import picks_from
    from replay.report import safety_rates
    from replay.run_data import load_run

    run = load_run(run_dir)
    m = run.metrics
    evaluations, qd = m["evaluations"], m["qd_score"]
    end_s = float(np.nanmax(m["run_time_s"])) if len(evaluations) else 0.0
    durations = m["end_s"] - m["start_s"]
    executing = float(np.nansum(durations))
    recovering = float(np.nansum(durations[np.array(run.modes) == "recover"]))

    def qd_at(k: int) -> float | None:
        reached = np.flatnonzero(evaluations >= k)
        return float(qd[reached[0]]) if len(reached) else None

    rates = safety_rates(run)
    # The model's picks from the 100th execution on (the figure): their error, its
    # ratio to the raw disagreement, to the predictive spread (the disagreement and the
    # noise the members predict: the model's whole stated uncertainty, before any
    # calibration) and to the calibrated expected error (replayed for a recording made
    # before the calibration; rfqd_rt.calibration).
    defaults = parse_config("").imagination
    picks = picks_from(
        [e.model_dump() for e in run.episodes], 100,
        window=max(defaults.calibration_window, 1), min_picks=defaults.calibration_min_picks,
    )  # fmt: skip
    return {
        "picks": None
        if picks is None
        else {
            "picks": picks.picks,
            "median_error_m": picks.median_error_m,
            "error_per_disagreement": picks.median_ratio,
            "error_per_predictive_spread": picks.median_predictive_ratio,
            "error_per_expected_error": picks.median_calibrated_ratio,
        },
        "executions": len(evaluations),
        "evaluations": int(evaluations[-1]) if len(evaluations) else 0,
        "run_time_s": end_s,
        "duty_cycle": executing / end_s if end_s > 0 else float("nan"),
        # The share of the run's time the robot spent executing recovery controllers.
        "recovering": recovering / end_s if end_s > 0 else float("nan"),
        "qd_at": {str(k): qd_at(k) for k in QD_AT},
        "final_qd_score": float(qd[-1]) if len(qd) else 0.0,
        "final_coverage": float(m["coverage"][-1]) if len(qd) else 0.0,
        "falls": rates["falls"],
        "zone_exits": rates["zone exits"],
        # The tipping rule's cost: executions stopped before they could tip the robot over.
        "tip_preemptions": rates["tip preemptions"],
    }


def table(cells: list[Cell], args: argparse.Namespace, state: State) -> str:
    # Long function: the paper's table is one long report; rfqd-rt experiment table replaces it.
    variants = list(dict.fromkeys(c.variant for c in cells))
    figures: dict[str, list[dict]] = {v: [] for v in variants}
    reasons: dict[str, list[str]] = {v: [] for v in variants}
    navigation: dict[str, dict[str, list[dict]]] = {v: {} for v in variants}
    for cell in cells:
        done = state.get(cell.name)
        if not done.get("run"):
            continue
        figures[cell.variant].append(cell_figures(args.out / "runs" / cell.name))
        reasons[cell.variant].append(done["run"]["stop_reason"])
        for case, result in done.get("navigation", {}).items():
            navigation[cell.variant].setdefault(case, []).append(result)
    seeds = sorted({c.seed for c in cells})
    overridden = "".join(f", {kv}" for kv in args.run_set)
    lines = [f"Simulated, {args.hours} h per cell, seeds {seeds}, learner.compute_scale "
             f"{args.compute_scale}{overridden}; median over seeds (min-max); paper's number "
             "in [brackets]; falls and zone exits summed over the cells (per hour of their "
             "robot time).",
             "", "| variant | cells | executions | ended by | falls | zone exits | tip preemptions "
             "| duty cycle | time recovering | " + " | ".join(f"QD@{k}" for k in QD_AT)
             + " | final coverage |", "|---" * (10 + len(QD_AT)) + "|"]  # fmt: skip
    for v in variants:
        fs, paper = figures[v], PAPER.get(v, {})
        ended: dict[str, int] = {}
        for reason in reasons[v]:
            ended[reason] = ended.get(reason, 0) + 1
        qd_cells = []
        for k in QD_AT:
            values = [f["qd_at"][str(k)] for f in fs if f["qd_at"][str(k)] is not None]
            qd_cells.append(_median_range(values, "{:.1f}") if values else "-")
        executions = _median_range([f["executions"] for f in fs])
        hours = sum(f["run_time_s"] for f in fs) / 3600.0  # the variant's robot time
        exits = _count_per_hour(sum(f["zone_exits"] for f in fs), hours)
        lines.append(
            f"| {v} | {len(fs)} | {executions}"
            + (f" [{paper['executions']}]" if "executions" in paper else "")
            + f" | {'; '.join(f'{n}x {r}' for r, n in ended.items()) or '-'} | "
            + f"{_count_per_hour(sum(f['falls'] for f in fs), hours)} | {exits}"
            + (f" [{paper['zone exits']}]" if "zone exits" in paper else "")
            + f" | {_median_range([f['tip_preemptions'] for f in fs], '{:.0f}')}"
            + f" | {_median_range([f['duty_cycle'] for f in fs], '{:.2f}')}"
            + (f" [{paper['duty cycle']}]" if "duty cycle" in paper else "")
            + " | "
            + f"{_median_range([100 * f['recovering'] for f in fs], '{:.1f}')} % | "
            + " | ".join(qd_cells)
            + f" | {_median_range([100 * f['final_coverage'] for f in fs], '{:.1f}')} % |"
        )
    with_picks = [v for v in variants if any(f.get("picks") for f in figures[v])]
    if with_picks:
        lines += [
            "",
            "The model's picks (BSP and imagined homing) from the 100th execution on: median "
            "error, error / disagreement, error / predictive spread (the disagreement and "
            "the noise the members predict) and error / expected error (the disagreement "
            "times the calibration's factor), median over seeds (min-max).",
            "",
            "| variant | picks | median error [target <= 6 cm] | error / disagreement "
            "[0.5-2] | error / predictive spread | error / expected error [0.5-2] |",
            "|---|---|---|---|---|---|",
        ]  # fmt: skip
        for v in with_picks:
            ps = [f["picks"] for f in figures[v] if f.get("picks")]
            lines.append(
                f"| {v} | {_median_range([p['picks'] for p in ps])} | "
                f"{_median_range([100 * p['median_error_m'] for p in ps], '{:.1f}')} cm | "
                f"{_median_range([p['error_per_disagreement'] for p in ps], '{:.2f}')} | "
                f"{_spread_ratios(ps)} | "
                f"{_median_range([p['error_per_expected_error'] for p in ps], '{:.2f}')} |"
            )
    cases = list(dict.fromkeys(c for v in variants for c in navigation[v]))
    if cases:
        lines += [
            "",
            "Navigation: goals reached / trials over all seeds, median actions (failures count "
            "their actions), trials ended by a fall.",
            "",
            "| variant | " + " | ".join(cases) + " |",
            "|---" * (1 + len(cases)) + "|",
        ]
        for v in variants:
            row = []
            for case in cases:
                results = [r for r in navigation[v].get(case, []) if "error" not in r]
                if not results:
                    row.append("-")
                    continue
                hits = sum(r["successes"] for r in results)
                trials = sum(r["trials"] for r in results)
                actions = [a for r in results for a in r["actions"]]
                falls = sum(r.get("falls", 0) for r in results)
                fell = f", {falls} fell" if falls else ""
                row.append(f"{hits}/{trials}, {statistics.median(actions):g} actions{fell}")
            lines.append(f"| {v} | " + " | ".join(row) + " |")
    matched = matched_variants(args)
    for v in variants:
        if v in matched:
            lines += ["", f"{v}: each seed's cell runs as many real evaluations as "
                      f"{matched[v]}'s of that seed (its navigation is the comparison at equal "
                      "evaluations)."]  # fmt: skip
    failed = [c.name for c in cells if state.get(c.name).get("failed")]
    if failed:
        lines += ["", f"failed cells (see {args.out}/logs/): {', '.join(failed)}"]
    errors = [
        f"{c.name} {case}: {r['error']}"
        for c in cells
        for case, r in state.get(c.name).get("navigation", {}).items()
        if "error" in r
    ]
    if errors:
        lines += ["", "navigation cases that ended in an error (run the command again to retry "
                  "them):", *(f"- {e}" for e in errors)]  # fmt: skip
    return "\n".join(lines) + "\n"


def navigation_success(cells: list[Cell], state: State) -> dict[str, dict[str, float]]:
    """Per variant and navigation case, the mean share of trials that reached the goal over
    the cells that have done that case (a table half done is not read as failures)."""
    shares: dict[str, dict[str, list[float]]] = {}
    for c in cells:
        for case, r in state.get(c.name).get("navigation", {}).items():
            if "error" not in r:
                by_case = shares.setdefault(c.variant, {})
                by_case.setdefault(case, []).append(r["successes"] / max(1, r["trials"]))
    return {
        v: {case: statistics.fmean(s) for case, s in by_case.items()}
        for v, by_case in shares.items()
    }


def figures(cells: list[Cell], args: argparse.Namespace, state: State) -> list[Path]:
    """progress.png (every finished cell overlaid), navigation.png, each cell's report."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from replay.report import write_comparison, write_report
    from replay.run_data import load_run

    runs = [load_run(args.out / "runs" / c.name) for c in cells if state.get(c.name).get("run")]
    written = [p for run in runs for p in write_report(run)]
    if len(runs) >= 2:
        written.append(write_comparison(runs, args.out / "progress.png"))
    bars = navigation_success(cells, state)
    if bars:
        figure = Figure(figsize=(10, 4), layout="constrained")
        ax = figure.subplots()
        cases = sorted({case for b in bars.values() for case in b})
        width = 0.8 / len(bars)
        for i, (v, hit) in enumerate(bars.items()):
            xs = [j + i * width for j in range(len(cases))]
            ax.bar(xs, [100 * hit.get(case, 0.0) for case in cases], width, label=v)
        ax.set_xticks([j + 0.4 - width / 2 for j in range(len(cases))], cases)
        ax.set_ylabel("goals reached (% of trials)")
        ax.legend()
        path = args.out / "navigation.png"
        figure.savefig(path, dpi=110)
        written.append(path)
    return written


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "paper")
    parser.add_argument("--seeds", type=int, default=4, help="seeds 0..N-1 (default 4)")
    parser.add_argument(
        "--only-seeds", type=int, nargs="+", metavar="S",
        help="run only these of the seeds 0..N-1 (one seed per machine, or one seed more "
        "of a table); the table is still of every cell done",
    )  # fmt: skip
    parser.add_argument("--hours", type=float, default=2.0, help="simulated time per cell")
    parser.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, choices=VARIANTS)
    parser.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2) // 2))
    parser.add_argument(
        "--compute-scale", type=float, default=2.0,
        help="learner.compute_scale of every cell (default: sequential RF-QD's duty cycle is "
        "the paper's 0.42 over 2 h, measured: 0.40-0.42 in seeds 0-3)",
    )  # fmt: skip
    parser.add_argument("--trials", type=int, default=5, help="navigation trials per maze")
    parser.add_argument(
        "--mazes", type=Path, nargs="*", default=sorted(MAZES.glob("*.toml")),
        help="maze files (default: the shipped ones; given with none: no maze trials, but "
        "the damaged-leg case still runs on the default maze unless --damage 0)",
    )  # fmt: skip
    parser.add_argument(
        "--damage", type=int, default=1, help="leg for RF-QD's damaged case (0: none)"
    )
    parser.add_argument(
        "--damage-kinds", nargs="+", default=list(DAMAGE_KINDS), choices=DAMAGE_KINDS,
        help="how the damaged leg is damaged, one case each (default: all)",
    )  # fmt: skip
    parser.add_argument(
        "--navigation-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
        help="override a key for the navigation trials, e.g. navigation.max_actions=50",
    )  # fmt: skip
    parser.add_argument(
        "--set", dest="run_set", action="append", default=[], metavar="SECTION.KEY=VALUE",
        help="override a key of every cell's run, e.g. model.mirror_augment=true (an "
        "ablation: give it its own --out; a table's cells must all share the same --set)",
    )  # fmt: skip
    parser.add_argument(
        "--random-matches", choices=[v for v in VARIANTS if v != "random-recovery"],
        metavar="VARIANT",
        help="the variant whose cell of a seed random-recovery's runs as many evaluations as "
        "(default rfqd-sequential; e.g. rfqd-concurrent to compare the mazes with it)",
    )  # fmt: skip
    parser.add_argument("--progress-s", type=float, default=60.0)
    parser.add_argument(
        "--table-only", action="store_true",
        help="run nothing: print the table of what is done (and write it to OUT/paper.md)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    for name, value, low in (("--seeds", args.seeds, 1), ("--jobs", args.jobs, 1),
                             ("--trials", args.trials, 1)):  # fmt: skip
        if value < low:
            parser.error(f"{name} {value}: must be at least {low}")
    outside = sorted(set(args.only_seeds or []) - set(range(args.seeds)))
    if outside:
        seeds = "0" if args.seeds == 1 else f"0-{args.seeds - 1}"
        parser.error(
            f"--only-seeds {outside[0]}: the table's seeds are {seeds} (--seeds {args.seeds})"
        )
    if not args.hours > 0 or not args.compute_scale > 0:
        parser.error("--hours and --compute-scale must be > 0")
    if not 0 <= args.damage <= 4:
        parser.error(f"--damage {args.damage}: must be a leg 1-4, or 0 for none")
    try:  # a bad key or value is refused here, not by every cell's run in turn
        parse_config("", args.run_set)
    except ConfigError as err:
        parser.error(f"--set: {err}")
    return args


def started_with_other_set(cells: list[Cell], args: argparse.Namespace, state: State) -> str | None:
    """The first cell already started with another ``--set``, ``--compute-scale`` or
    ``--hours`` than this call's, as a line (a table's cells share all three: its first line
    names them), or a matched cell started matching another variant (``--random-matches``).
    Another ``--hours`` would extend a cut cell but leave a finished one as it was, so the
    table would mix durations under a header naming one."""
    matched = matched_variants(args)
    for cell in cells:
        done = state.get(cell.name)
        if not done and not (args.out / "runs" / cell.name).exists():
            continue
        recorded = done.get("set", [])  # cells of tables before --set ran without
        if recorded != args.run_set:
            return (
                f"{cell.name} in {state.path} was started with --set {recorded or 'none'}, "
                f"this call gives {args.run_set or 'none'}: give the same, or another --out"
            )
        # Neither was recorded before 2026-12-21: an entry without it is not checked.
        for key, flag, given in (("compute_scale", "--compute-scale", args.compute_scale),
                                 ("hours", "--hours", args.hours)):  # fmt: skip
            recorded_value = done.get(key)
            if recorded_value is not None and recorded_value != given:
                return (
                    f"{cell.name} in {state.path} was started with {flag} {recorded_value}, "
                    f"this call gives {given}: give the same, or another --out"
                )
        # Not recorded before 2026-12-24: such a cell matched MATCHED's variant.
        recorded_match = done.get("matches")
        given_match = matched.get(cell.variant)
        if recorded_match is not None and given_match is not None and recorded_match != given_match:
            return (
                f"{cell.name} in {state.path} runs as many evaluations as {recorded_match}'s "
                f"cell, this call matches {given_match}'s: give --random-matches "
                f"{recorded_match}, or another --out"
            )
    return None


def navigation_done(entry: dict) -> set[str]:
    """A cell's navigation cases that are done: a case that ended in an error is not (the
    next call tries it again)."""
    results = entry.get("navigation", {})
    return {case for case, result in results.items() if "error" not in result}


def finished(cell: Cell, args: argparse.Namespace, state: State) -> bool:
    """Run and every navigation case done (not ended in an error)."""
    done = state.get(cell.name)
    cases = {case for case, _ in navigation_cases(cell, args)}
    return bool(done.get("run")) and cases <= navigation_done(done)


def run_cells(
    todo: list[Cell], args: argparse.Namespace, state: State, progress: Progress,
    stopping: Stopping,
) -> None:  # fmt: skip
    """Run ``todo``, ``args.jobs`` at a time, until done or ``stopping``."""
    # Matched cells last: the pool starts cells in order, so a matched cell's reference
    # has started before it waits for it (no worker waits on a cell not yet started).
    futures: dict[str, concurrent.futures.Future] = {}
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        matched = matched_variants(args)
        for c in sorted(todo, key=lambda c: c.variant in matched):
            reference = reference_cell(c, args)
            wait = futures.get(reference.name) if reference is not None else None
            futures[c.name] = pool.submit(run_cell, c, args, state, progress, stopping, wait)
        for future in futures.values():
            future.result()


@contextlib.contextmanager
def table_lock(out: Path):  # type: ignore[no-untyped-def]
    """Hold ``OUT/paper.lock`` while this call runs cells: yields None, or, if another
    paper.py holds it, that one's pid as a string. Two on one folder would each rewrite
    ``cells.json`` from what they read at their start (losing the other's cells) and could
    run the same cell in the same run folder; the lock goes with the process, even killed."""
    with (out / "paper.lock").open("a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            yield lock.read().strip() or "?"
            return
        lock.seek(0)
        lock.truncate()
        lock.write(str(os.getpid()))
        lock.flush()
        yield None


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    (args.out / "logs").mkdir(parents=True, exist_ok=True)
    if args.table_only:
        return _main(args)
    with table_lock(args.out) as holder:
        if holder is not None:
            print(f"paper.py: error: {args.out} is in use by another paper.py (pid {holder}): "
                  "one call per folder; run more cells at once with --jobs, or give another "
                  "--out", file=sys.stderr)  # fmt: skip
            return 2
        return _main(args)


def _main(args: argparse.Namespace) -> int:
    """Run what is not done (unless --table-only), then write and print the table."""
    try:
        state = State(args.out / "cells.json")
    except ValueError as err:
        print(f"paper.py: error: {err}", file=sys.stderr)
        return 2
    cells = [Cell(v, s) for v in args.variants for s in range(args.seeds)]
    mismatch = started_with_other_set(cells, args, state)
    if mismatch is not None:
        print(f"paper.py: error: {mismatch}", file=sys.stderr)
        return 2
    if not args.table_only:
        chosen = [c for c in cells if args.only_seeds is None or c.seed in args.only_seeds]
        todo = [c for c in chosen if not finished(c, args, state)]
        progress = Progress(args.progress_s, len(todo), args.out / "runs", args.hours * 3600)
        progress.say(f"{len(chosen)} cells, {len(chosen) - len(todo)} done already; "
                     f"{args.jobs} at a time; state in {state.path}")  # fmt: skip
        stopping = Stopping()
        handled = (signal.SIGINT, signal.SIGTERM)
        before = {signum: signal.signal(signum, stopping.request) for signum in handled}
        try:
            run_cells(todo, args, state, progress, stopping)
        finally:
            for signum, handler in before.items():
                signal.signal(signum, handler)
        if stopping.requested():
            unfinished = sum(not finished(c, args, state) for c in chosen)
            print(f"stopped: {unfinished} of {len(chosen)} cells not finished; run the same "
                  "command again to go on (cut cells continue from their checkpoints)")  # fmt: skip
            return 130
        for path in figures(cells, args, state):
            if path.parent == args.out:
                print(f"wrote {path}")
    text = table(cells, args, state)
    (args.out / "paper.md").write_text(text, encoding="utf-8")
    print(text, end="")
    return 1 if any(state.get(c.name).get("failed") for c in cells) else 0


if __name__ == "__main__":
    sys.exit(main())
