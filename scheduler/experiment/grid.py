"""An experiment's cells scheduled on Dask distributed: a local cluster of processes by
default, any running Dask scheduler (``--cluster tcp://HOST:8786``), or SLURM/PBS/SGE/LSF
workers through dask-jobqueue (the file's ``[cluster]``).

A cell is a task running :func:`scheduler.experiment.cell.run_cell` on a worker: its own
`rfqd-rt run` process (a daemon and its learner: two cores), then its navigation. A worker
that dies mid-cell loses nothing: Dask gives its task to another worker, which resumes the
cell from its checkpoint. A cell that fails is one line and the others go on. Running the
same command again keeps the finished cells and continues the cut ones.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import socket
import subprocess
import time
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, TextIO

from scheduler.experiment.cell import (
    EXPERIMENT_FILE,
    CellError,
    CellTask,
    NavigationCase,
    read_record,
    run_cell,
)
from scheduler.experiment.progress import LiveView
from scheduler.experiment.spec import ExperimentError, ExperimentSpec

__all__ = ["cell_tasks", "prepare_folder", "run_experiment"]

ROOT = Path(__file__).resolve().parents[2]


def commit_of_code() -> str:
    """The commit of the code running here (``unknown`` outside a git checkout)."""
    try:
        done = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"],
            capture_output=True, text=True, timeout=10, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return done.stdout.strip() or "unknown"


def cell_tasks(spec: ExperimentSpec, out: Path, experiment_id: str,
               only_seeds: Sequence[int] | None = None) -> list[CellTask]:  # fmt: skip
    """The cells' tasks, matched variants after their references."""
    tasks = []
    budget = ["--speed", "max", "--set", 'bus.listen=["tcp/127.0.0.1:0"]']
    if spec.hours > 0:
        budget += ["--duration", f"{spec.hours * 3600:g}"]
    if spec.evaluations > 0:
        budget += ["--evaluations", str(spec.evaluations)]
    for cell in spec.cells(only_seeds):
        variant = spec.variant(cell.variant)
        start = ["--seed", str(cell.seed)]
        for override in spec.run_overrides(cell.variant):
            start += ["--set", override]
        tasks.append(CellTask(
            out=str(out), experiment_id=experiment_id, name=cell.name, start_args=tuple(start),
            budget_args=tuple(budget), navigation=navigation_cases(spec, variant.damage),
            matches=None if variant.matches is None else f"{variant.matches}-s{cell.seed}",
        ))  # fmt: skip
    return tasks


def navigation_cases(spec: ExperimentSpec, damage: bool) -> tuple[NavigationCase, ...]:
    nav = spec.navigation
    common = ["--trials", str(nav.trials)]
    for override in nav.overrides:
        common += ["--set", override]
    cases = [NavigationCase(maze.stem, maze.stem, ("--maze", str(maze), *common))
             for maze in nav.mazes]  # fmt: skip
    if damage:
        for case in nav.damage:
            slug = f"damage-leg{case.leg}-{case.kind}"
            args = ("--damage", str(case.leg), "--damage-kind", case.kind, *common)
            cases.append(NavigationCase(case.label, slug, args))
    return tuple(cases)


def prepare_folder(spec: ExperimentSpec, out: Path) -> str:
    """Make (or take up again) the experiment's folder; returns its id.

    Raises:
        ExperimentError: ``out`` holds another experiment (one its cells would mix with).
    """
    out.mkdir(parents=True, exist_ok=True)
    marker = out / EXPERIMENT_FILE
    if marker.exists():
        try:
            recorded = json.loads(marker.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise ExperimentError(f"{marker}: not an experiment's record ({err})") from None
        if recorded.get("shape") != shape_of(spec):
            raise ExperimentError(
                f"{out} holds the cells of another experiment ({recorded.get('name')}, "
                f"digest {recorded.get('digest')}): give the same file, or another --out"
            )
        recorded.update(text=spec.text, digest=spec.digest)  # seeds may have been added
        _write_json(marker, recorded)
        return str(recorded["id"])
    experiment_id = uuid.uuid4().hex[:12]
    _write_json(marker, {
        "id": experiment_id, "name": spec.name, "digest": spec.digest, "shape": shape_of(spec),
        "text": spec.text, "commit": commit_of_code(), "client_host": socket.gethostname(),
        "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    })  # fmt: skip
    return experiment_id


def shape_of(spec: ExperimentSpec) -> str:
    """What a folder's cells depend on: everything but the seeds, the cluster and the words."""
    shape = {
        "hours": spec.hours, "evaluations": spec.evaluations, "set": list(spec.overrides),
        "variants": [[v.name, list(v.overrides), v.damage, v.matches] for v in spec.variants],
        "navigation": [[str(m.name) for m in spec.navigation.mazes], spec.navigation.trials,
                       list(spec.navigation.overrides),
                       [[d.leg, d.kind] for d in spec.navigation.damage]],
    }  # fmt: skip
    return json.dumps(shape, sort_keys=True)


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True), encoding="utf-8")
    tmp.replace(path)


def _run_after(task: CellTask, *_after: object) -> dict[str, Any]:
    """:func:`run_cell` once the cells it depends on (its arguments after ``task``) are done."""
    return run_cell(task)


@contextlib.contextmanager
def dask_client(spec: ExperimentSpec, *, address: str | None, workers: int | None) -> Iterator[Any]:
    """A Dask client: of the scheduler at ``address``, of the file's ``[cluster]`` (through
    dask-jobqueue), or of a local cluster of ``workers`` processes (default: one per two
    cores, an RF-QD cell being a daemon and its learner)."""
    from dask.distributed import Client, LocalCluster

    if address is not None:
        with Client(address, timeout="30s") as client:
            yield client
        return
    if spec.cluster is not None:
        import dask_jobqueue

        kinds = {"slurm": "SLURMCluster", "pbs": "PBSCluster", "sge": "SGECluster",
                 "lsf": "LSFCluster"}  # fmt: skip
        cluster_type = getattr(dask_jobqueue, kinds[spec.cluster.kind])
        with cluster_type(**spec.cluster.options) as cluster:
            cluster.scale(jobs=spec.cluster.jobs)
            with Client(cluster) as client:
                yield client
        return
    n = workers or max(1, (os.cpu_count() or 2) // 2)
    # ":0": the scheduler's HTTP server (and dashboard) on a free port, never 8787's clash
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as client:  # fmt: skip
        yield client


def run_experiment(
    spec: ExperimentSpec, out: Path, *, address: str | None = None, workers: int | None = None,
    only_seeds: Sequence[int] | None = None, progress_s: float = 30.0, stream: TextIO,
) -> int:  # fmt: skip
    """Every cell of ``spec`` not done yet in ``out``; 0 when all are done, 1 if one failed,
    130 on Ctrl-C (the cut cells continue from their checkpoints next time).

    Raises:
        ExperimentError: ``out`` holds another experiment, or another run uses it.
    """
    experiment_id = prepare_folder(spec, out)
    with folder_lock(out) as holder:
        if holder is not None:
            raise ExperimentError(
                f"{out} is in use by another rfqd-rt experiment run (pid {holder}): one run "
                "per folder (more cells at once: more workers)"
            )
        return _run_grid(spec, out, experiment_id, address=address, workers=workers,
                         only_seeds=only_seeds, progress_s=progress_s, stream=stream)  # fmt: skip


@contextlib.contextmanager
def folder_lock(out: Path) -> Iterator[str | None]:
    """Hold ``OUT/experiment.lock`` for this run: yields None, or the pid of the run that
    holds it (two runs would start the same cells twice). It goes with the process."""
    with (out / "experiment.lock").open("a+") as lock:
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


def _run_grid(
    spec: ExperimentSpec, out: Path, experiment_id: str, *, address: str | None,
    workers: int | None, only_seeds: Sequence[int] | None, progress_s: float, stream: TextIO,
) -> int:  # fmt: skip
    from dask.distributed import as_completed

    tasks = cell_tasks(spec, out, experiment_id, only_seeds)
    todo = [t for t in tasks if read_record(out, t.name).get("status") != "done"]
    print(f"experiment {spec.name}: {len(tasks)} cells, {len(tasks) - len(todo)} done already; "
          f"results in {out}", file=stream, flush=True)  # fmt: skip
    view = LiveView(out, spec, [t.name for t in tasks], stream=stream)
    failed: list[str] = []
    if not todo:
        return 0
    with dask_client(spec, address=address, workers=workers) as client:
        print(f"dask: {client.scheduler.address}, dashboard {client.dashboard_link}",
              file=stream, flush=True)  # fmt: skip
        futures: dict[str, Any] = {}
        for task in todo:
            after = [futures[task.matches]] if task.matches in futures else []
            futures[task.name] = client.submit(
                _run_after, task, *after, key=f"{task.name}-{experiment_id}", pure=False,
            )  # fmt: skip
        names = {f.key: n for n, f in futures.items()}
        try:
            pending = as_completed(list(futures.values()), with_results=False)
            last = time.monotonic()
            while not pending.is_empty():
                for future in pending.next_batch(block=False):
                    failed += _report(future, names[future.key], stream)
                if time.monotonic() - last >= progress_s:
                    view.show()
                    last = time.monotonic()
                time.sleep(0.5)
            view.show()
        except KeyboardInterrupt:
            for future in futures.values():
                future.cancel()
            print("stopped: the running cells checkpoint and stop; run the same command again "
                  "to go on", file=stream, flush=True)  # fmt: skip
            return 130
    done = sum(read_record(out, t.name).get("status") == "done" for t in tasks)
    print(
        f"experiment {spec.name}: {done} of {len(tasks)} cells done"
        + (f", failed: {', '.join(failed)}" if failed else ""),
        file=stream,
        flush=True,
    )
    return 1 if failed else 0


def _report(future: Any, name: str, stream: TextIO) -> list[str]:
    """One line for a finished cell; ``[name]`` if it failed."""
    try:
        record = future.result()
    except CellError as err:
        print(f"cell {name} failed: {err}", file=stream, flush=True)
        return [name]
    except Exception as err:  # a worker's own error (e.g. lost too often): still one line
        print(f"cell {name} failed: {type(err).__name__}: {err}", file=stream, flush=True)
        return [name]
    stop = record.get("stop", {})
    print(f"cell {name} done: {stop.get('evaluations')} evaluations, "
          f"{stop.get('stop_reason')} ({record.get('host')})", file=stream, flush=True)  # fmt: skip
    return []
