"""A fleet: several robots, one learner, one model, one shared archive (scheduler/fleet/launch.py,
scheduler/learner_node.FleetShare)."""

from __future__ import annotations

import asyncio
import csv
import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from replay.buffer import TransitionBuffer
from rfqd_rt.algorithm import RFQD, Context, Outcome
from rfqd_rt.pose import Pose2D
from scheduler.fleet.launch import FleetPlan, FleetProgress
from scheduler.learner.client import LearnerClient, LearnerState
from scheduler.learner.node import FleetShare, LearnerNode
from scheduler.protocol import learner as proto
from scheduler.runtime.bus import Bus
from tests.helpers import SMALL_RUN_FLAGS, small_rfqd_config, wait_until

CLI = [sys.executable, "-m", "scheduler.cli"]


def _robot(name: str, config, transitions, descriptors):  # type: ignore[no-untyped-def]
    """A robot's real side: its archive after a few executions, its buffer, its bus."""
    import dataclasses

    config = dataclasses.replace(config, run=dataclasses.replace(config.run, name=name))
    algorithm = RFQD(config)
    context = Context(pose=Pose2D(0.0, 0.0, 0.0), state=transitions.states[0])
    for d in descriptors:
        plan = algorithm.plan(context)
        algorithm.tell(plan, Outcome(-1.0, np.array(d), 0.0))  # type: ignore[arg-type]
    buffer = TransitionBuffer(10_000)
    buffer.add(transitions, execution=0)
    return config, algorithm, context, buffer, Bus(name)


def test_one_model_of_every_robots_transitions_and_one_archive_of_every_robots_executions(
    robot_transitions,
) -> None:
    config = small_rfqd_config()
    half = len(robot_transitions) // 2
    from rfqd_rt.transitions import Transitions

    parts = [
        Transitions(robot_transitions.states[s], robot_transitions.actions[s],
                    robot_transitions.next_states[s])
        for s in (slice(0, half), slice(half, None))
    ]  # fmt: skip
    robots = [
        _robot("a", config, parts[0], [(0.04, 0.0), (0.0, 0.08), (0.12, 0.02)]),
        _robot("b", config, parts[1], [(-0.20, 0.0), (0.0, -0.16), (-0.12, -0.12)]),
    ]
    fleet_messages: list[proto.FleetArchiveMessage] = []
    trained: dict[str, list[proto.TrainOutcome]] = {"a": [], "b": []}

    async def main():  # type: ignore[no-untyped-def]
        fleet_bus = Bus("lab")
        fleet_bus.subscribe(proto.FleetArchiveMessage, fleet_messages.append, remote=False)
        share = FleetShare(fleet_bus)
        share.start()
        nodes, clients = [], []
        for cfg, algorithm, context, buffer, bus in robots:
            nodes.append(LearnerNode(bus, name="fleet-learner", fleet=share))
            client = LearnerClient(
                config=cfg, bus=bus, algorithm=algorithm, buffer=buffer, episodes=lambda: 1,
                reference_state=lambda context=context: context.state,
                on_trained=trained[cfg.run.name].append,
            )  # fmt: skip
            clients.append(client)
            nodes[-1].start()
            client.start()
            client.attach_in_process("fleet-learner")
        for client in clients:  # each retrains (on both robots' data), adopts, imagines
            await client.between_executions()
        for (_cfg, algorithm, context, _buffer, _bus), client, sign in zip(
            robots, clients, (1, -1), strict=True
        ):
            request = algorithm.plan(context)
            while not hasattr(request, "genotype"):  # the BSP's pick, from the learner
                selection = await client.select(context, request.purpose)  # type: ignore[union-attr]
                request = algorithm.complete(context, request, selection)  # type: ignore[arg-type]
            outcome = Outcome(-0.5, np.array([0.3, 0.3]) * sign, 0.0)
            algorithm.tell(request, outcome)  # type: ignore[arg-type]
            client.told(request, 1)  # type: ignore[arg-type]
        client_a = clients[0]
        await client_a.between_executions()  # more imagined candidates to choose from
        client_a.prefetch(robots[0][2], np.zeros(24))
        selection = await client_a.select(robots[0][2], "explore")
        await asyncio.get_running_loop().run_in_executor(None, nodes[1].wait_idle)
        await asyncio.sleep(0)  # the fleet's archive message is posted to the loop
        for client in clients:  # before a checkpoint: the model and imagination, a pair
            await client.snapshot()
        for client in clients:
            await client.close()
        share.close()
        return share, selection

    share, selection = asyncio.run(main())
    assert share.core is not None
    # Each retraining took both robots' transitions.
    for outcomes in trained.values():
        assert outcomes
        assert outcomes[0].transitions == len(robot_transitions)
    # The shared archive holds the executions of both robots: a's and b's corners.
    descriptors = share.core.replica.descriptors
    assert np.any(np.all(np.isclose(descriptors, [0.3, 0.3]), axis=1))
    assert np.any(np.all(np.isclose(descriptors, [-0.3, -0.3]), axis=1))
    assert np.any(descriptors[:, 0] < -0.1)
    assert np.any(descriptors[:, 0] > 0.1)
    assert len(share.core.replica) > max(len(r[1].archive) for r in robots)
    # One progress message per tell, counting both robots.
    assert fleet_messages[-1].evaluations == 2
    assert fleet_messages[-1].robots == {"a": 1, "b": 1}
    assert selection is not None
    assert selection.chosen
    # a's final choice was told to the learner as it started: it counts for b's novelty.
    shared = share.core.replica
    assert len(share.novelty_elites("b", shared)) == len(shared) + 1
    assert len(share.novelty_elites("a", shared)) == len(shared)
    # b retrained from a's model and adopted after a: both checkpoint the shared model (a's
    # came with its snapshot) with its imagination, so both checkpoints restore.
    assert share.core.model_version == 2
    for _cfg, algorithm, *_ in robots:
        assert algorithm.model_version == 2
        assert algorithm.snapshot is not None
        assert algorithm.snapshot.model_version == 2
        assert algorithm.snapshot.imagination is not None


def test_a_robots_pick_counts_for_the_others_novelty_until_its_tell() -> None:
    from rfqd_rt.qd import make_archive

    share = FleetShare()
    archive = make_archive(small_rfqd_config())
    archive.add(np.zeros(24), -1.0, np.array([0.1, 0.0]), np.zeros(1))
    assert share.picked("a", np.array([0.3, 0.3])) == 1
    assert share.novelty_elites("b", archive).tolist() == [[0.1, 0.0], [0.3, 0.3]]
    assert share.novelty_elites("a", archive).tolist() == [[0.1, 0.0]]  # not its own
    nothing = proto.ArchiveDeltaMessage(removed_ids=[], ids=[], genotypes=[], fitnesses=[],
                                      descriptors_m=[], extras=[], size=1)  # fmt: skip
    share.told("a", proto.TellJob(episode=3, genotype=[0.0] * 24, archive=nothing), archive)
    assert share.novelty_elites("b", archive).tolist() == [[0.1, 0.0]]  # told: an elite or not
    # A pick stopped for tipping the robot is no longer in flight, and was no evaluation.
    share.picked("b", np.array([0.2, 0.2]))
    tipped = proto.TellJob(episode=4, genotype=[0.0] * 24, archive=nothing, tipped=True)
    share.told("b", tipped, archive)
    assert share.novelty_elites("a", archive).tolist() == [[0.1, 0.0]]
    assert share._evaluations == {"a": 1}
    share.close()


def test_a_robot_with_another_model_is_refused_by_the_fleet(robot_transitions) -> None:
    a = _robot("a", small_rfqd_config(), robot_transitions, [(0.04, 0.0)])
    b = _robot("b", small_rfqd_config("model.hidden_units=16"), robot_transitions, [(0.0, 0.1)])
    changes: list[tuple[LearnerState, str]] = []

    async def main() -> None:
        share = FleetShare()
        share.start()
        for cfg, algorithm, context, buffer, bus in (a, b):
            LearnerNode(bus, name="fleet-learner", fleet=share).start()
            client = LearnerClient(
                config=cfg, bus=bus, algorithm=algorithm, buffer=buffer, episodes=lambda: 1,
                reference_state=lambda context=context: context.state,
                on_change=lambda state, why: changes.append((state, why)),
            )  # fmt: skip
            client.start()
            client.attach_in_process("fleet-learner")
            await asyncio.get_running_loop().run_in_executor(None, share.nodes[-1].wait_idle)
            for _ in range(20):
                await asyncio.sleep(0.01)  # the sync's answer comes back through the loop
            await client.close()
        share.close()

    asyncio.run(main())
    assert changes[0][0] is LearnerState.READY
    lost = [why for state, why in changes if state is LearnerState.LOST]
    assert len(lost) == 1, changes
    assert "[model] differ from the fleet's" in lost[0]


def test_the_progress_writes_the_shared_archive_and_a_line_per_robot(tmp_path: Path) -> None:
    plan = FleetPlan(robots=2, name="lab", listen="tcp/127.0.0.1:7500", run_dir=tmp_path)
    with (tmp_path / "fleet.csv").open("w", newline="") as out:
        progress = FleetProgress(plan, out)
        shared = proto.FleetArchiveMessage(
            robot="lab-2", episode=4, robot_time_s=25.0, evaluations=9, robots={"lab-1": 4,
            "lab-2": 5}, size=7, coverage=0.02, qd_score=12.5, max_fitness=-0.1,
        )  # fmt: skip
        progress.update("rfqd/lab/fleet/archive", shared.wire)
        progress.update("rfqd/other/fleet/archive", shared.wire)  # another fleet's: ignored
        progress.update("rfqd/lab-1/status", b"{not json")  # unreadable: ignored
    text = progress.render()
    assert "lab-1" in text
    assert "lab-2" in text
    assert "starting" in text
    assert "shared archive: 9 evaluations, 7 elites" in text
    rows = list(csv.reader((tmp_path / "fleet.csv").open()))
    assert len(rows) == 1
    assert rows[0][1:5] == ["lab-2", "4", "25.000", "9"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fleet", "--robots", "0"], "--robots 0: must be 1 to 16"),
        (["fleet", "--name", "a/b"], "must be letters, digits, - or _"),
        (["fleet", "--listen", "udp/1.2.3.4:5"], "must be a tcp/<host>:<port> endpoint"),
        (["fleet", "--variant", "no-da"], "a fleet shares its model and archive through"),
        (["fleet", "--variant", "best"], "--variant best: must be one of rfqd"),
        (["learner", "--fleet", "lab"], "--fleet NAME and --robots NAME... go together"),
        (["learner", "--fleet", "lab", "--robots", "x", "x"], "a robot is named twice"),
        (["learner", "--fleet", "lab", "--robots", "lab"], "also a robot's name"),
    ],
)
def test_fleet_arguments_that_cannot_work_are_one_line(
    argv: list[str], message: str, capsys
) -> None:
    from scheduler.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert message in err
    assert len(err) < 200


def test_resume_needs_a_fleets_folder_and_a_new_fleet_a_fresh_one(tmp_path: Path, capsys) -> None:
    from scheduler.cli import main

    assert main(["fleet", "--resume", str(tmp_path)]) == 2
    assert "no fleet.json there (not a fleet's folder)" in capsys.readouterr().err
    FleetPlan(robots=1, name="f", listen="tcp/127.0.0.1:7500", run_dir=tmp_path).save()
    assert main(["fleet", "--run-dir", str(tmp_path)]) == 2
    assert "already a fleet's folder" in capsys.readouterr().err
    assert json.loads((tmp_path / "fleet.json").read_text())["robots"] == 1  # left alone


@pytest.mark.slow
def test_a_fleet_survives_its_robot_learner_and_router_dying_stops_on_ctrl_c_and_resumes(
    tmp_path: Path,
) -> None:
    from replay.integrity import check_run
    from rfqd_rt.config import BusConfig
    from scheduler.navigation.repertoire import _run_archive, fleet_archive, load_repertoire
    from scheduler.runtime.errors import BusError
    from scheduler.tools.monitor import list_robots
    from tests.helpers import free_tcp_endpoint

    endpoint = free_tcp_endpoint()
    folder = tmp_path / "fleet"
    robots = ("lab-1", "lab-2")
    fleet = subprocess.Popen(
        [*CLI, "fleet", "--robots", "2", "--name", "lab", "--listen", endpoint, "--run-dir",
         str(folder), "--evaluations", "60", "--speed", "max", "--every", "1", *SMALL_RUN_FLAGS],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip

    def rows() -> list[dict[str, str]]:
        path = folder / "fleet.csv"
        return list(csv.DictReader(path.open())) if path.exists() else []

    def pids(role: str) -> list[int]:
        found = subprocess.run(["pgrep", "-f", "--", role], capture_output=True, text=True)
        return [int(p) for p in found.stdout.split()]

    client = BusConfig(mode="client", listen=(), connect=(endpoint,))

    def listed() -> list[str] | None:
        try:
            return list_robots(client, wait_s=0.5)
        except BusError:  # no router there (yet)
            return None

    try:
        wait_until(lambda: len({r["robot"] for r in rows()}) == 2, "both robots judged", 120)
        # One robot dies: the others go on. The learner dies: the fleet starts another,
        # every robot syncs it. The router dies: the fleet starts it again.
        for role in (f"--name lab-2 .*{folder}", f"learner --connect {endpoint}",
                     f"router --listen {endpoint}"):  # fmt: skip
            [pid] = pids(role)
            subprocess.run(["kill", "-9", str(pid)])
        wait_until(lambda: listed() is not None, "the router started again", 30)
        # Everybody reconnects to the new router, as a monitor sees it (zenoh retries every
        # second or so; the deadline is generous for a loaded machine).
        wait_until(lambda: listed() == ["lab-1"], "the surviving robot back", 60)
        before = len(rows())
        wait_until(lambda: len(rows()) >= before + 2, "the survivor judged by the new learner", 60)
        fleet.send_signal(signal.SIGINT)  # Ctrl-C: robots first, then learner and router
        output, _ = fleet.communicate(timeout=120)
    finally:
        if fleet.poll() is None:
            fleet.kill()
    assert "lab-2 ended (exit -9); the others go on" in output, output
    assert "the learner exited -9: starting it again" in output
    assert "the router exited -9: starting it again" in output
    assert "fleet: stopping the robots" in output
    assert fleet.returncode == 1  # one robot did not end well
    assert pids(endpoint) == []  # router, learner and daemons: all gone
    for robot in robots:
        assert check_run(folder / robot).problems == []  # each recorded locally: whole
    assert "learner lost" in (folder / "logs" / "lab-1.log").read_text()

    # Continue the same fleet, both robots (the killed one too) from their checkpoints.
    done = {r: int(list(csv.DictReader((folder / r / "metrics.csv").open()))[-1]["evaluations"])
            for r in robots}  # fmt: skip
    budget = max(done.values()) + 2
    judged = len(rows())
    resumed = subprocess.run(
        [*CLI, "fleet", "--resume", str(folder), "--evaluations", str(budget), "--every", "30"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert len(rows()) >= judged + 2 * len(robots)  # appended, nothing before it lost
    for robot in robots:
        metrics = list(csv.DictReader((folder / robot / "metrics.csv").open()))
        assert metrics[-1]["evaluations"] == str(budget)
    # The fleet's repertoire (what `rfqd-rt navigate FLEET_DIR` walks with): every robot's
    # checkpointed archive judged into one; every robot's checkpoint restores.
    merged, _config, name = fleet_archive(folder)
    own = [len(_run_archive(folder / robot)[0]) for robot in robots]
    assert name == "lab"
    assert own[0] <= len(merged) <= sum(own)  # the first robot's all kept, then judged
    repertoire, _ = load_repertoire(folder)
    assert len(repertoire) == len(merged)
    assert repertoire.source == "fleet lab"
