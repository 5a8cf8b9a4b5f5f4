"""Chaos: SIGKILL the daemon (and its learner) at bad moments, resume, and check the run.

A concurrent RF-QD run on the simulated robot (``rfqd-rt run --speed max``, a learner
process of its own) is killed ``--kills`` times with SIGKILL, each time followed by
``rfqd-rt run --resume``. The kills are spread over the moments that matter, watched on the
daemon's bus: right as a model is adopted (``/model``), as a checkpoint is about to be
written (the ``snapshot`` job to the learner), right after an execution is reported
(``/episode``, the recorder then flushes), and at random. ``--learner-kills`` times, the
learner process alone is killed (the daemon must go on and start another).

Then :func:`replay.integrity.check_run` checks the folder: every resume succeeded,
``metrics.csv`` numbers its executions 0, 1... with none twice and evaluations that never go
down, every MCAP segment reads, at most one execution lost per kill, and the checkpoint's
archive equals the recorded executions judged again. Prints the counts.

    python -m bench.reliability.chaos [--kills 20] [--learner-kills 5] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.common import ROOT
from replay.integrity import check_run
from replay.run_directory import read_metrics

MOMENTS = ("model adopted", "checkpoint", "execution reported", "random")
# Small enough to retrain and checkpoint often in a few wall seconds; the zones are wide so
# that nothing but the kills ends a segment.
SMALL = [
    "--set", "model.hidden_units=64", "--set", "model.max_epochs=10",
    "--set", "imagination.batch_size=64", "--set", "qd.initial_random=3",
    "--set", "model.retrain_every=3", "--set", "zones.exploration_radius_m=50",
    "--set", "zones.recovery_radius_m=100",
]  # fmt: skip


def free_endpoint() -> str:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


def daemon(args: list[str], endpoint: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "scheduler.cli", *args, "--set", f'bus.listen=["{endpoint}"]'],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip


def learner_of(pid: int) -> int | None:
    """The daemon's learner process (its child running the spawn entry point)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            status = (entry / "status").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = next((line.split()[1] for line in status.splitlines()
                     if line.startswith("PPid:")), None)  # fmt: skip
        if ppid == str(pid) and b"spawn_main" in cmdline:
            return int(entry.name)
    return None


def kill_at(process: subprocess.Popen, endpoint: str, moment: str, rng: random.Random) -> str:
    """SIGKILL ``process`` at ``moment``; returns what it was killed at."""
    import zenoh

    from rfqd_rt.config import BusConfig
    from scheduler.runtime.bus import open_zenoh
    from scheduler.tools.monitor import client_bus_config

    done = threading.Event()
    if moment == "random":
        deadline = time.monotonic() + rng.uniform(1.0, 6.0)
        while time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.05)
        process.send_signal(signal.SIGKILL)
        return moment
    key = {"model adopted": "model", "checkpoint": "learner/job",
           "execution reported": "episode"}[moment]  # fmt: skip

    def on_sample(sample: zenoh.Sample) -> None:
        if done.is_set():
            return
        job = json.loads(sample.payload.to_bytes()).get("job") if key == "learner/job" else None
        if job is not None and job["kind"] != "snapshot":
            return
        process.send_signal(signal.SIGKILL)
        done.set()

    with open_zenoh(client_bus_config(BusConfig(), [endpoint])) as session:
        subscriber = session.declare_subscriber(f"rfqd/qutee/{key}", on_sample)
        while not done.wait(0.1) and process.poll() is None:
            pass
        subscriber.undeclare()
    if process.poll() is None and not done.is_set():
        process.send_signal(signal.SIGKILL)
    return moment


def chaos(kills: int, learner_kills: int, seed: int, evaluations: int, out=sys.stdout) -> dict:  # type: ignore[no-untyped-def]
    rng = random.Random(seed)
    with tempfile.TemporaryDirectory(prefix="rfqd-chaos-") as tmp:
        run_dir = Path(tmp) / "run"
        endpoint = free_endpoint()
        first = ["run", "--speed", "max", "--seed", str(seed), "--evaluations",
                 str(evaluations), "--run-dir", str(run_dir), *SMALL]  # fmt: skip
        process = daemon(first, endpoint)
        at: dict[str, int] = {}
        resumes = failures = 0
        learner_killed = 0
        for k in range(kills):
            moment = MOMENTS[k % len(MOMENTS)]
            if (
                k
                and k % max(1, kills // max(1, learner_kills)) == 0
                and learner_killed < learner_kills
            ):
                time.sleep(rng.uniform(0.5, 2.0))
                pid = None
                for _ in range(100):  # the learner comes up a few seconds after its daemon
                    pid = learner_of(process.pid)
                    if pid is not None or process.poll() is not None:
                        break
                    time.sleep(0.1)
                if pid is not None:
                    os.kill(pid, signal.SIGKILL)
                    learner_killed += 1
            at[kill_at(process, endpoint, moment, rng)] = at.get(moment, 0) + 1
            process.wait(timeout=120)
            if process.returncode == 0:  # it finished before the kill landed
                break
            rows = (
                len(read_metrics(run_dir / "metrics.csv"))
                if (run_dir / "metrics.csv").exists()
                else 0
            )
            print(
                f"kill {k + 1}/{kills} at {moment}: {rows} executions so far", file=out, flush=True
            )
            endpoint = free_endpoint()
            process = daemon(["run", "--resume", str(run_dir)], endpoint)
            resumes += 1
            time.sleep(0.5)
            if process.poll() not in (None, 0):
                failures += 1
                print(f"  resume failed: {process.communicate()[1][-500:]}", file=out)
                break
        process.wait(timeout=600)
        finished = process.returncode == 0
        if not finished:
            failures += 1
        report = check_run(run_dir)
    return {
        "kills": sum(at.values()),
        "at": at,
        "learner_kills": learner_killed,
        "resumes": resumes,
        "failed_resumes": failures,
        "finished": finished,
        "integrity": report,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--learner-kills", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--evaluations", type=int, default=120)
    args = parser.parse_args()
    r = chaos(args.kills, args.learner_kills, args.seed, args.evaluations)
    i = r["integrity"]
    moments = ", ".join(f"{n} at {m}" for m, n in r["at"].items())
    print(f"\n{r['kills']} SIGKILLs of the daemon ({moments}), "
          f"{r['learner_kills']} of the learner alone")  # fmt: skip
    print(f"resumes: {r['resumes']}, failed: {r['failed_resumes']}; run finished: {r['finished']}")
    print(f"executions {i.executions}, evaluations {i.evaluations}, segments {i.segments} "
          f"({i.torn_segments} torn, read to their last chunk), executions lost in flight "
          f"{i.unfinished} (at most one per kill: {i.unfinished <= r['kills']})")  # fmt: skip
    print("integrity: " + ("whole" if i.whole else "; ".join(i.problems)))


if __name__ == "__main__":
    main()
