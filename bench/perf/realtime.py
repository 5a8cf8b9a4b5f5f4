"""Does the runtime keep real time while it learns? The simulated robot, paced at --speed 1.

Runs RF-QD on the simulated Qutee at 1x real time for ``--seconds`` (default 150) of wall
time per schedule, first ``concurrent`` then ``sequential``, with the learner's results used
when they arrive as on hardware (``learner.cost = "wall"``: in a reproducible simulation the
world would wait for a learner slower than its cost model, and that waiting is not what is
measured here), and prints:

(a) control-tick lateness (wall clock: how late each 50 Hz tick ran behind its paced
    deadline), p50 / p99 / max, split by whether the learner node (its own process, on
    zenoh, as ``rfqd-rt run`` spawns it) was busy at that tick, from the same concurrent
    run; target: p99 busy at most 1 ms above p99 idle;
(b) the robot's duty cycle: wall time executing controllers over wall time since the
    first execution started, concurrent vs sequential; target at least 0.97 concurrent;
Also the lateness of a bare 50 Hz sleep loop on this machine, the floor under (a): a shared
machine's scheduler alone can be tens of ms late.

(c) watchdog reaction: first state outside the exploration zone -> controller stopped,
    p50 / p99 / max over the preemptions of both runs (the exploration zone is shrunk to
    ``--exploration-radius``, beta to a third of it, so that there are some);
(d) the zenoh round trip of the learner's answers, wall clock from the job's issue to its
    result, p50 / p99: the BSP's selection and its prefetched shortlist, and the rest.

With ``--foxglove`` a third run, concurrent again, serves the live Foxglove view from the
daemon (``foxglove.enabled``) with a WebSocket client subscribed to every channel, and (a),
(b) and (c) are printed for it beside the run without: the view must not disturb the loop.

    python -m bench.perf.realtime [--seconds 150] [--seed 0] [--foxglove]
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import selectors
import sys
import threading
import time

import numpy as np

from drivers.sim_mocap import SimulatedMocap
from drivers.sim_qutee import QuteeSimulation, SimulatedQutee
from rfqd_rt import messages as msg
from rfqd_rt.algorithm import RFQD
from rfqd_rt.config import parse_config
from rfqd_rt.seeding import rng_for
from scheduler.episode import EpisodeReport
from scheduler.foxglove.live import FoxgloveFeed, FoxgloveServer
from scheduler.foxglove.scene import scene_for
from scheduler.runtime.bus import Bus, open_zenoh, with_concrete_ports
from scheduler.runtime.clock import SimulatedTimeEventLoop, run_simulated
from scheduler.session import Session


class FoxgloveClient(threading.Thread):
    """A Foxglove WebSocket client subscribed to every channel, counting what it gets."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.messages = 0
        self.bytes = 0
        self.stop = threading.Event()

    def run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        import websockets

        async with websockets.connect(self.url, subprotocols=["foxglove.sdk.v1"]) as ws:
            next_id = 0
            while not self.stop.is_set():
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(data, str):
                    message = json.loads(data)
                    if message["op"] == "advertise":
                        subscriptions = []
                        for channel in message["channels"]:
                            subscriptions.append({"id": next_id, "channelId": channel["id"]})
                            next_id += 1
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": subscriptions}))  # fmt: skip
                else:
                    self.messages += 1
                    self.bytes += len(data)


def run_schedule(
    schedule: str, seconds: float, seed: int, radius_m: float, foxglove: bool = False
) -> dict:
    config = parse_config(
        "",
        [
            "run.speed=1", f"run.seed={seed}", f"run.schedule={schedule}", "learner.cost=wall",
            f"run.duration_s={seconds}", f"zones.exploration_radius_m={radius_m}",
            f"zones.beta_m={min(0.3, radius_m / 3):.3f}",
        ],
    )  # fmt: skip
    config = dataclasses.replace(config, bus=with_concrete_ports(config.bus))
    lateness: list[tuple[float, str | None]] = []
    executions_wall: list[tuple[float, float]] = []
    reports: list[EpisodeReport] = []
    round_trips: dict[str, list[float]] = {}
    server = FoxgloveServer.start(config.run.name, config.foxglove) if foxglove else None
    client = None
    if server is not None:
        client = FoxgloveClient(server.url)
        client.start()
    with QuteeSimulation(config.sim) as world, open_zenoh(config.bus) as zenoh_session:
        robot = SimulatedQutee(world, config.robot)
        mocap = SimulatedMocap(world, config.mocap, rng_for(seed, "mocap"))

        async def main():
            loop = asyncio.get_running_loop()
            assert isinstance(loop, SimulatedTimeEventLoop)
            bus = Bus(config.run.name, session=zenoh_session, loop=loop)
            session = Session(
                config=config, robot=robot, mocap=mocap, algorithm=RFQD(config), bus=bus,
                on_episode=reports.append,
            )  # fmt: skip

            def on_command(message: msg.CommandMessage) -> None:
                learner = session.learner
                activity = learner.activity if learner is not None else None
                lateness.append((loop.pacing_lag_s(), None if activity == "idle" else activity))

            def on_episode(message: msg.EpisodeMessage) -> None:
                end_wall = time.monotonic()
                executions_wall.append((end_wall - (message.end_s - message.start_s), end_wall))

            bus.subscribe(msg.CommandMessage, on_command, remote=False)
            bus.subscribe(msg.EpisodeMessage, on_episode, remote=False)
            if server is not None:
                FoxgloveFeed(server, scene_for(config.run.name, config.foxglove)).attach(bus)
            try:
                return await session.run()
            finally:
                if session.learner is not None:
                    round_trips.update(session.learner.stats.round_trips_s)
                bus.close()

        summary = run_simulated(main, world, speed=1.0)
    received = (0, 0)
    if server is not None and client is not None:
        client.stop.set()
        client.join(5)
        received = (client.messages, client.bytes)
        server.close()
    busy_time = sum(end - start for start, end in executions_wall)
    span = executions_wall[-1][1] - executions_wall[0][0]
    return {
        "schedule": schedule,
        "summary": summary,
        "lateness": lateness,
        "duty": busy_time / span,
        "reactions": [r.preempt_latency_s for r in reports if r.preempt_latency_s is not None],
        "trainings": summary.model_version,
        "round_trips": round_trips,
        "foxglove_received": received,
    }


def bare_timer_lateness(seconds: float) -> list[float]:
    """Lateness of a bare 50 Hz selector sleep on this machine: the floor under (a)."""
    selector = selectors.DefaultSelector()
    start = time.monotonic()
    late = []
    for k in range(1, int(seconds * 50) + 1):
        deadline = start + k / 50.0
        wait = deadline - time.monotonic()
        if wait > 0:
            selector.select(wait)
        late.append(time.monotonic() - deadline)
    return late


def percentiles_ms(values: list[float]) -> str:
    if not values:
        return "no samples"
    a = 1000.0 * np.asarray(values)
    return (
        f"p50 {np.percentile(a, 50):6.2f} ms  p99 {np.percentile(a, 99):6.2f} ms  "
        f"max {a.max():6.2f} ms  ({len(a)} samples)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=150.0, help="wall time per schedule")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--exploration-radius", type=float, default=0.3)
    parser.add_argument(
        "--foxglove", action="store_true", help="a third run with a Foxglove client connected"
    )
    args = parser.parse_args()
    if args.seconds < 120:
        print("note: the issue asks for at least 2 minutes per schedule", file=sys.stderr)
    runs = {}
    for name in ("concurrent", "sequential", *(["foxglove"] if args.foxglove else [])):
        schedule = "concurrent" if name == "foxglove" else name
        print(f"running {name} for {args.seconds:.0f} s at 1x ...", flush=True)
        runs[name] = run_schedule(
            schedule, args.seconds, args.seed, args.exploration_radius, foxglove=name == "foxglove"
        )
        s = runs[name]["summary"]
        print(
            f"  {s.evaluations} evaluations (+{s.preempted} preempted), model v{s.model_version}",
            flush=True,
        )

    concurrent = runs["concurrent"]
    busy = [late for late, activity in concurrent["lateness"] if activity]
    idle = [late for late, activity in concurrent["lateness"] if not activity]
    print("\n(a) control-tick lateness, concurrent run:")
    print(f"  learner busy: {percentiles_ms(busy)}")
    for activity in ("training", "imagining", "training and imagining"):
        during = [late for late, a in concurrent["lateness"] if a == activity]
        print(f"    of which {activity:9s} {percentiles_ms(during)}")
    print(f"  learner idle: {percentiles_ms(idle)}")
    if busy and idle:
        excess = 1000.0 * (np.percentile(busy, 99) - np.percentile(idle, 99))
        print(f"  p99 busy - p99 idle = {excess:+.2f} ms (target <= +1 ms)")
    sequential_late = [late for late, _ in runs["sequential"]["lateness"]]
    print(f"  sequential run, all ticks: {percentiles_ms(sequential_late)}")
    if "foxglove" in runs:
        for name in ("concurrent", "foxglove"):
            late = [late for late, _ in runs[name]["lateness"]]
            print(f"  {name:10s} run, all ticks: {percentiles_ms(late)}")
        messages, size = runs["foxglove"]["foxglove_received"]
        print(f"  (the Foxglove client received {messages} messages, {size / 1e6:.1f} MB)")
    floor = percentiles_ms(bare_timer_lateness(20))
    print(f"  bare 50 Hz sleep, no robot (this machine's floor): {floor}")
    print("\n(b) duty cycle (time executing controllers / wall time):")
    for schedule, run in runs.items():
        print(f"  {schedule:10s} {run['duty']:.3f}")
    print(
        f"  ratio concurrent / sequential = {concurrent['duty'] / runs['sequential']['duty']:.3f}"
        " (target: concurrent >= 0.97)"
    )
    if "foxglove" in runs:
        print(
            f"  watchdog reaction with the client: {percentiles_ms(runs['foxglove']['reactions'])}"
        )
    reactions = concurrent["reactions"] + runs["sequential"]["reactions"]
    print("\n(c) watchdog reaction (first outside state -> controller stopped):")
    print(f"  {percentiles_ms(reactions)} (control period 20 ms)")
    print("\n(d) learner round trip over zenoh (job issued -> result back), concurrent run:")
    for kind in ("shortlist", "select", "imagine", "commit", "tell", "snapshot", "train"):
        trips = concurrent["round_trips"].get(kind)
        if trips:
            print(f"  {kind:9s} {percentiles_ms(trips)}")


if __name__ == "__main__":
    main()
