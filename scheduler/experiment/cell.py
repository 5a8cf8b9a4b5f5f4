"""One cell of an experiment, as a worker runs it: its `rfqd-rt run` (or the rest of it,
from its checkpoint), then its navigation trials, each an `rfqd-rt` process.

Everything a cell writes is in the experiment's folder, which every worker must share:

- ``cells/<cell>/``: the cell's run folder (``rfqd-rt run --run-dir``), its navigation
  trials under ``cells/<cell>/navigation/<case>/``;
- ``records/<cell>.json``: what the cell did (status, host, wall time, how its run stopped,
  its navigation cases), replaced atomically after every step;
- ``records/<cell>.lock``: held while a worker runs the cell, and by its processes: a cell
  restarted on another worker after its first worker died waits until the dead worker's
  processes are gone (they get SIGTERM when their worker dies: they checkpoint and stop);
- ``logs/<cell>.log``: the processes' output.

A worker that does not see the folder the experiment was started with (no
``experiment.json`` with this experiment's id) refuses the cell in one line: on a cluster
without a shared filesystem nothing would be collected, so nothing is run.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["CellError", "CellTask", "NavigationCase", "interrupted", "read_record", "run_cell"]

EXPERIMENT_FILE = "experiment.json"
CLI = (sys.executable, "-m", "scheduler.cli")
# A run that stopped for one of these (or a signal, "SIGTERM received") was cut short, not
# finished: it is continued.
INTERRUPTED = ("stop requested", "stopped by the operator")


def interrupted(stop_reason: str | None) -> bool:
    """Whether a run that stopped for ``stop_reason`` was cut short (continue it)."""
    return stop_reason is None or stop_reason in INTERRUPTED or stop_reason.endswith(" received")


LOCK_WAIT_S = 600.0  # how long a restarted cell waits for a dead worker's processes


class CellError(RuntimeError):
    """A cell could not run (one line: what and where)."""


@dataclass(frozen=True)
class NavigationCase:
    """One case of a cell's trials: its label in the tables and the navigate arguments."""

    label: str
    slug: str  # its folder under cells/<cell>/navigation/
    args: tuple[str, ...]


@dataclass(frozen=True)
class CellTask:
    """What a worker needs to run one cell (picklable, paths as strings)."""

    out: str  # the experiment's folder, shared by every worker
    experiment_id: str  # written in out/experiment.json: the worker sees the right folder
    name: str  # "<variant>-s<seed>"
    start_args: tuple[str, ...]  # `rfqd-rt run` arguments of a fresh start (no --run-dir)
    budget_args: tuple[str, ...]  # budget and pacing, given to a start and to a resume
    navigation: tuple[NavigationCase, ...] = ()
    matches: str | None = None  # run as many evaluations as this cell's run made
    env: dict[str, str] = field(default_factory=dict)  # extra environment of the processes

    @property
    def folder(self) -> Path:
        return Path(self.out)

    @property
    def run_dir(self) -> Path:
        return self.folder / "cells" / self.name


def read_record(out: Path, name: str) -> dict[str, Any]:
    """The record of cell ``name`` in the experiment folder ``out`` ({} if none yet)."""
    try:
        record = json.loads((out / "records" / f"{name}.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def _write_record(out: Path, name: str, record: dict[str, Any]) -> None:
    path = out / "records" / f"{name}.json"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record, indent=1, sort_keys=True), encoding="utf-8")
    tmp.replace(path)


def run_cell(task: CellTask) -> dict[str, Any]:
    """Run what is left of ``task``'s cell on this worker; returns its record.

    Raises:
        CellError: the folder is not shared with this worker, the run failed, or the
            reference cell of a matched one has not run.
    """
    out = task.folder
    _check_shared(task)
    (out / "records").mkdir(exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    with _cell_lock(out / "records" / f"{task.name}.lock") as lock_fd:
        record = read_record(out, task.name)
        record.update(host=socket.gethostname(), worker_pid=os.getpid(), status="running")
        _write_record(out, task.name, record)
        started = time.monotonic()
        try:
            if not _run_done(record):
                record["stop"] = _run(task, lock_fd)
            record.setdefault("navigation", {})
            for case in task.navigation:
                if case.label not in record["navigation"]:
                    record["navigation"][case.label] = _navigate(task, case, lock_fd)
                    _write_record(out, task.name, record)
        except CellError as err:
            record.update(status="failed", error=str(err))
            _write_record(out, task.name, record)
            raise
        record.update(status="done", error=None)
        record["wall_s"] = record.get("wall_s", 0.0) + time.monotonic() - started
        _write_record(out, task.name, record)
        return record


def _check_shared(task: CellTask) -> None:
    marker = task.folder / EXPERIMENT_FILE
    try:
        seen = json.loads(marker.read_text(encoding="utf-8")).get("id")
    except (OSError, ValueError, AttributeError):
        seen = None
    if seen != task.experiment_id:
        raise CellError(
            f"worker on {socket.gethostname()} does not see the experiment's folder "
            f"{task.folder} (no {EXPERIMENT_FILE} of this experiment): every worker must "
            "share the output folder (a cluster's shared filesystem)"
        )


@contextlib.contextmanager
def _cell_lock(path: Path) -> Iterator[int]:
    """An exclusive flock on ``path``, waiting up to :data:`LOCK_WAIT_S`; yields its fd,
    which the cell's processes inherit so that it is held until they are gone too."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + LOCK_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise CellError(f"{path}: another worker's processes hold the cell") from None
                time.sleep(0.5)
        yield fd
    finally:
        os.close(fd)


def _run_done(record: dict[str, Any]) -> bool:
    stop = record.get("stop")
    return isinstance(stop, dict) and not interrupted(stop.get("stop_reason"))


def _run(task: CellTask, lock_fd: int) -> dict[str, Any]:
    """The cell's run to its budget: started, or resumed from its checkpoint."""
    from replay.run_directory import RunDirectory

    budget = list(task.budget_args)
    if task.matches is not None:
        reference = RunDirectory(task.folder / "cells" / task.matches).stop_record()
        if reference is None:
            raise CellError(f"{task.name} runs as many evaluations as {task.matches}, which "
                            "has not run")  # fmt: skip
        budget += ["--evaluations", str(max(1, int(reference["evaluations"])))]
    run_dir = task.run_dir
    if (run_dir / "checkpoint").exists():
        argv = [*CLI, "run", "--resume", str(run_dir), *budget]
    else:
        if run_dir.exists():  # started but never checkpointed: nothing worth keeping
            shutil.rmtree(run_dir)
        argv = [*CLI, "run", *task.start_args, "--run-dir", str(run_dir), *budget]
    code, last = _process(argv, task, lock_fd)
    stop = RunDirectory(run_dir).stop_record()
    if code != 0 or stop is None:
        raise CellError(f"{task.name}: rfqd-rt run exited {code}: {last}")
    if interrupted(stop["stop_reason"]):
        raise CellError(f"{task.name}: interrupted ({stop['stop_reason']}): run the "
                        "experiment again to go on from its checkpoint")  # fmt: skip
    return stop


def _navigate(task: CellTask, case: NavigationCase, lock_fd: int) -> dict[str, Any]:
    folder = task.run_dir / "navigation" / case.slug
    if folder.exists():  # a case cut short: its trials again from the first
        shutil.rmtree(folder)
    argv = [*CLI, "navigate", str(task.run_dir), *case.args, "--out", str(folder)]
    code, last = _process(argv, task, lock_fd)
    if code != 0 or not (folder / "results.csv").is_file():
        return {"error": f"rfqd-rt navigate exited {code}: {last}"}
    return {"folder": str(folder.relative_to(task.folder))}


def _process(argv: Sequence[str], task: CellTask, lock_fd: int) -> tuple[int, str]:
    """Run ``argv`` to its end, its output appended to the cell's log; its exit code and
    last line. It dies with this worker (SIGTERM), and holds the cell's lock meanwhile."""
    log = task.folder / "logs" / f"{task.name}.log"
    last = ""
    with log.open("a", encoding="utf-8") as sink:
        sink.write(f"$ {' '.join(argv[2:])}\n")
        sink.flush()
        process = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **task.env}, pass_fds=(lock_fd,),
            preexec_fn=_die_with_parent,
        )  # fmt: skip
        try:
            assert process.stdout is not None
            for line in process.stdout:
                sink.write(line)
                if line.strip():
                    last = line.strip()
            return process.wait(), last
        finally:
            if process.poll() is None:  # this task was cancelled: stop the run as SIGINT does
                process.send_signal(signal.SIGINT)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    process.wait(timeout=30)


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the worker process dies (Linux's prctl)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def task_dict(task: CellTask) -> dict[str, Any]:
    """The task as plain data (for the experiment's own records)."""
    return asdict(task)
