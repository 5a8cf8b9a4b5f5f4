"""Does the run recorder keep up, and what does it cost the event loop?

(a) 2,000 messages per second for ``--seconds`` (default 10), paced on the wall clock, in
    the real mix of the streams (mocap 40 %, state, joints and command 20 % each, plus an
    episode and an archive message every 250 messages), through the daemon's in-process bus
    into a :class:`scheduler.recorder.RunRecorder`: messages published vs recorded vs read
    back from run.mcap (a drop is any difference), the recorder's CPU share of the loop
    thread (``thread_time`` spent recording / wall time) and its cost per message; median
    of ``--repeats`` (default 3). Then the same messages unpaced: the most it sustains.
(b) the real workload: RF-QD on the simulated robot at 1x real time for ``--real-seconds``
    (default 30) with the recorder on: messages per second and the recorder's CPU share;
(c) the recording's size per robot-hour as a user gets it: ``rfqd-rt run --speed max
    --duration D`` (``--size-duration``, default 30 min of run time: retrainings and their
    weights included), MB of ``run.mcap`` per hour of run time with the default
    ``recording.rates`` and ``weights_every``, and with every stream and model recorded,
    split by topic. Target: at most 100 MB per robot-hour.

    python -m bench.perf.recording [--seconds 10] [--repeats 3] [--real-seconds 30]
                                       [--size-duration 30m]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
import time
from pathlib import Path

from bench.common import ROOT
from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from replay.mcap_file import read_recording
from replay.run_directory import RunDirectory
from rfqd_rt import messages as msg
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import parse_config
from rfqd_rt.seeding import rng_for
from scheduler.recorder import RunRecorder
from scheduler.runtime.bus import Bus
from scheduler.runtime.clock import run_simulated
from scheduler.session import Session

RATE_HZ = 2000.0


def message_mix(n: int) -> list[msg.Message]:
    """``n`` messages in the daemon's proportions, with realistic field values."""
    pose = msg.PoseMessage(x_m=0.1, y_m=-0.2, yaw_rad=0.3)
    twelve = [0.1 * i for i in range(12)]
    out: list[msg.Message] = []
    for i in range(n):
        t = i / RATE_HZ
        kind = i % 5
        if i % 250 == 249:
            out.append(msg.EpisodeMessage(
                index=i // 250, mode="explore", reason="bsp", outcome="completed",
                genotype=[0.5] * 24, start=pose, end=pose, descriptor_m=(0.1, 0.2), fitness=-0.3,
                verdict="added", start_s=t - 5, end_s=t, missed_ticks=0, max_lateness_s=0.001,
                model_version=1,
            ))  # fmt: skip
            out.append(
                msg.ArchiveMessage(
                    evaluations=i // 250,
                    size=10,
                    coverage=0.1,
                    qd_score=12.0,
                    max_fitness=-0.1,
                    mean_fitness=-0.5,
                )
            )
        elif kind in (0, 1):
            out.append(
                msg.MocapMessage(
                    capture_time_s=t,
                    receive_time_s=t + 0.002,
                    position_m=(0.1, -0.2, 0.08),
                    quaternion_xyzw=(0.0, 0.0, 0.1, 0.99),
                    valid=True,
                )
            )
        elif kind == 2:
            out.append(msg.StateMessage(
                time_s=t, published_s=t, pose=pose, height_m=0.08,
                linear_velocity_m_s=(0.01, 0.02, 0.0), yaw_rate_rad_s=0.1, tilt_rad=0.02,
                distance_from_centre_m=0.22, position_std_m=0.001, frame="update",
            ))  # fmt: skip
        elif kind == 3:
            out.append(msg.JointsMessage(time_s=t, positions_rad=twelve, velocities_rad_s=twelve))
        else:
            out.append(msg.CommandMessage(time_s=t, episode=i // 250, targets_rad=twelve))
    return out


class TimedRecorder(RunRecorder):
    """The recorder with the CPU time of its bus callback summed (``busy_s``): the timing
    lives here, not on the daemon's hot path."""

    busy_s = 0.0

    def _on_message(self, message: msg.Message) -> None:
        started = time.thread_time()
        try:
            super()._on_message(message)
        finally:
            self.busy_s += time.thread_time() - started


def synthetic(seconds: float, *, paced: bool) -> dict[str, float]:
    config = parse_config("", [])
    messages = message_mix(int(RATE_HZ * seconds))
    with tempfile.TemporaryDirectory() as tmp:
        directory = RunDirectory.at(Path(tmp) / "run")
        bus = Bus("qutee")
        recorder = TimedRecorder(directory, config, bus, clock=time.monotonic)
        start = time.monotonic()
        for i, message in enumerate(messages):
            if paced and i % 20 == 0:  # 20 messages per 10 ms, like a loop turn's burst
                wait = start + i / RATE_HZ - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            bus.publish(message)
        wall = time.monotonic() - start
        recorder.close()
        read_back = len(read_recording(directory.mcap_path).messages)
    return {
        "published": len(messages), "recorded": recorder.recorded, "read_back": read_back,
        "wall_s": wall, "rate_hz": len(messages) / wall, "cpu_share": recorder.busy_s / wall,
        "us_per_message": recorder.busy_s / len(messages) * 1e6,
    }  # fmt: skip


def real_workload(seconds: float) -> dict[str, float]:
    config = parse_config("", ["run.speed=1", f"run.duration_s={seconds}"])
    with tempfile.TemporaryDirectory() as tmp, QuteeSimulation(config.sim) as world:
        directory = RunDirectory.at(Path(tmp) / "run")
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng_for(0, "mocap"))
        holder: dict[str, TimedRecorder] = {}

        async def main() -> None:
            bus = Bus("qutee", loop=asyncio.get_running_loop())
            session = Session(config=config, robot=robot, mocap=mocap, algorithm=RFQD(config),
                              bus=bus)  # fmt: skip
            holder["recorder"] = TimedRecorder(directory, config, bus, clock=session.run_time_s)
            try:
                await session.run()
            finally:
                holder["recorder"].close()

        start = time.monotonic()
        run_simulated(main, world, speed=1.0)
        wall = time.monotonic() - start
        recorder = holder["recorder"]
        read_back = len(read_recording(directory.mcap_path).messages)
        size = directory.mcap_path.stat().st_size
    return {
        "recorded": recorder.recorded, "read_back": read_back, "wall_s": wall,
        "rate_hz": recorder.recorded / wall, "cpu_share": recorder.busy_s / wall,
        "us_per_message": recorder.busy_s / max(recorder.recorded, 1) * 1e6,
        "mb_per_hour": size / wall * 3600 / 1e6,
    }  # fmt: skip


def recording_size(duration_s: float, *extra: str) -> dict:
    """MB of run.mcap per hour of run time of a whole CLI run, and its split by topic."""
    import subprocess
    import sys

    from mcap.reader import make_reader

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        subprocess.run(
            [sys.executable, "-m", "scheduler.cli", "run", "--speed", "max", "--seed", "1",
             "--duration", str(duration_s), "--run-dir", str(run_dir),
             "--set", 'bus.listen=["tcp/127.0.0.1:0"]', *extra],
            check=True, capture_output=True, cwd=ROOT,
        )  # fmt: skip
        path = run_dir / "run.mcap"
        size = path.stat().st_size
        by_topic: dict[str, int] = {}
        with path.open("rb") as f:
            reader = make_reader(f)
            for _, channel, message in reader.iter_messages(log_time_order=False):
                topic = channel.topic.split("/", 2)[-1]
                by_topic[topic] = by_topic.get(topic, 0) + len(message.data)
            attached = sum(len(a.data) for a in reader.iter_attachments())
    hours = duration_s / 3600.0
    raw = sum(by_topic.values()) + attached
    top = sorted(by_topic.items(), key=lambda kv: -kv[1])[:5]
    return {
        "mb_per_hour": size / 1e6 / hours,
        "weights_share": attached / raw,
        "top": [(t, b / raw) for t, b in top],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--real-seconds", type=float, default=30.0)
    parser.add_argument("--size-duration", type=str, default="30m")
    args = parser.parse_args()
    from scheduler.cli import parse_duration_s

    size_s = parse_duration_s(args.size_duration)

    print(f"(a) {RATE_HZ:.0f} messages/s for {args.seconds:g} s, paced, {args.repeats} runs")
    runs = [synthetic(args.seconds, paced=True) for _ in range(args.repeats)]
    for r in runs:
        drop = r["published"] - r["read_back"]
        print(f"    published {r['published']}  recorded {r['recorded']}  read back "
              f"{r['read_back']}  dropped {drop}  achieved {r['rate_hz']:.0f}/s  "
              f"CPU share {r['cpu_share']:.1%}  {r['us_per_message']:.1f} us/message")  # fmt: skip
    print(f"    median CPU share {statistics.median(r['cpu_share'] for r in runs):.1%}, "
          f"median {statistics.median(r['us_per_message'] for r in runs):.1f} us/message, "
          f"dropped in total {sum(r['published'] - r['read_back'] for r in runs)}")  # fmt: skip
    fast = [synthetic(args.seconds, paced=False) for _ in range(args.repeats)]
    print(
        f"    unpaced: median {statistics.median(r['rate_hz'] for r in fast):.0f} messages/s "
        f"sustained through bus + recorder (headroom "
        f"{statistics.median(r['rate_hz'] for r in fast) / RATE_HZ:.1f}x over {RATE_HZ:.0f}/s)"
    )

    print(f"(b) RF-QD on the simulated robot at 1x for {args.real_seconds:g} s, recorder on")
    r = real_workload(args.real_seconds)
    print(
        f"    {r['recorded']} messages ({r['rate_hz']:.0f}/s), read back {r['read_back']}, "
        f"recorder CPU share {r['cpu_share']:.2%} of the wall time, "
        f"{r['us_per_message']:.1f} us/message, {r['mb_per_hour']:.0f} MB of MCAP per hour"
    )
    print(f"(c) rfqd-rt run --speed max --duration {size_s:.0f}: MB of run.mcap per robot-hour")
    for label, extra in (
        ("defaults (recording.rates, weights_every)", ()),
        ("defaults without the Foxglove channels", ("--set", "recording.foxglove=false")),
        ("every stream and model", ("--set", "recording.rates=[]", "--set",
                                    "recording.weights_every=1")),
    ):  # fmt: skip
        c = recording_size(size_s, *extra)
        split = ", ".join(f"{t} {share:.0%}" for t, share in c["top"])
        print(f"    {label}: {c['mb_per_hour']:.0f} MB per hour (target <= 100); weights "
              f"{c['weights_share']:.0%} of the raw bytes; largest topics: {split}")  # fmt: skip


if __name__ == "__main__":
    main()
