"""A router deployment: zenoh's router, clients, TLS and access control, on loopback.

The TLS tests make their own certificate authority and certificates with the ``openssl``
command line (CN = the client's role, as ``scheduler/deploy/access_control.json5`` names
them); the end-to-end test runs a router, two daemons (one with its learner) and monitors
as processes.
"""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from rfqd_rt import messages as msg
from rfqd_rt.config import BusConfig, ConfigError, RouterConfig, parse_config
from scheduler.fleet.router import open_router
from scheduler.runtime.bus import Bus, BusError, open_zenoh, zenoh_config
from scheduler.tools.monitor import list_robots
from tests.helpers import ROOT, SMALL_RUN_FLAGS, wait_until, wait_until_async

SHIPPED_ACL = ROOT / "scheduler" / "deploy" / "access_control.json5"

CLI = [sys.executable, "-m", "scheduler.cli"]


def _free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _client(endpoint: str, **tls: str | bool) -> BusConfig:
    return BusConfig(mode="client", listen=(), connect=(endpoint,), **tls)  # type: ignore[arg-type]


# --- configuration ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["bus.mode=client"], "bus.listen = ['tcp/127.0.0.1:7447']: a client listens nowhere"),
        (["bus.mode=client", "bus.listen=[]"], "bus.connect = []: a client needs the router"),
        (["bus.tls_certificate='a.pem'"], "give both or neither"),
        (['bus.listen=["tls/127.0.0.1:7447"]'], "a tls/ endpoint needs bus.tls_root_ca"),
    ],
)
def test_bus_settings_that_cannot_work_are_one_line(overrides: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_config("", overrides)


def test_a_missing_tls_file_or_acl_is_one_line(tmp_path: Path) -> None:
    bus = BusConfig(tls_root_ca_certificate=str(tmp_path / "nope.pem"))
    with pytest.raises(BusError, match=r"TLS file .*nope\.pem does not exist"):
        open_router(bus, RouterConfig(listen=(f"tls/127.0.0.1:{_free_port()}",)))
    broken = tmp_path / "acl.json5"
    broken.write_text("{ enabled: true, rules: [ { id: 3 } ] }")
    with pytest.raises(BusError, match="is not zenoh's access_control object"):
        open_router(BusConfig(), RouterConfig(listen=(), access_control=str(broken)))


# --- TLS and access control ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def certificates(tmp_path_factory) -> Path:
    """A CA and a certificate per role, made here (openssl), valid for localhost."""
    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl command to make test certificates")
    folder = tmp_path_factory.mktemp("certificates")

    def run(*argv: str) -> None:
        subprocess.run(["openssl", *argv], cwd=folder, check=True, capture_output=True)

    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run("req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=rfqd-rt test CA")  # fmt: skip
    (folder / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for role in ("router", "daemon", "operator", "viewer", "stranger"):
        run("req", *ec, "-keyout", f"{role}-key.pem", "-out", f"{role}.csr", "-subj", f"/CN={role}")
        sign = ["-CA", "ca.pem", "-CAkey", "ca-key.pem", "-CAcreateserial", "-days", "2"]
        run("x509", "-req", "-in", f"{role}.csr", *sign, "-out", f"{role}.pem",
            "-extfile", "san.cnf")  # fmt: skip
    return folder


def _tls(folder: Path, role: str | None) -> dict[str, str]:
    keys = {"tls_root_ca_certificate": str(folder / "ca.pem")}
    if role is not None:
        keys |= {"tls_certificate": str(folder / f"{role}.pem"),
                 "tls_private_key": str(folder / f"{role}-key.pem")}  # fmt: skip
    return keys


def test_over_tls_a_client_without_a_certificate_cannot_connect(certificates: Path) -> None:
    endpoint = f"tls/localhost:{_free_port()}"
    router = open_router(
        BusConfig(**_tls(certificates, "router")), RouterConfig(listen=(endpoint,))
    )
    try:
        with open_zenoh(_client(endpoint, **_tls(certificates, "daemon"))):
            pass  # a certificate signed by the CA: in
        with (
            pytest.raises(BusError, match="cannot open zenoh"),
            open_zenoh(_client(endpoint, **_tls(certificates, None))),
        ):
            pass
        with (
            pytest.raises(BusError, match="cannot open zenoh"),
            open_zenoh(
                _client(endpoint.replace("tls/", "tcp/"))  # plain TCP to a TLS port
            ),
        ):
            pass
    finally:
        router.close()


def test_the_shipped_access_control_lets_an_operator_command_and_a_viewer_only_read(
    certificates: Path,
) -> None:
    endpoint = f"tls/localhost:{_free_port()}"
    router = open_router(
        BusConfig(**_tls(certificates, "router")),
        RouterConfig(listen=(endpoint,), access_control=str(SHIPPED_ACL)),
    )

    async def main() -> tuple[list[str], list[float], list[str]]:
        loop = asyncio.get_running_loop()
        sessions = {
            role: open_zenoh(_client(endpoint, **_tls(certificates, role)))
            for role in ("daemon", "operator", "viewer", "stranger")
        }
        entered = {role: cm.__enter__() for role, cm in sessions.items()}
        try:
            buses = {role: Bus("q", session=s, loop=loop) for role, s in entered.items()}
            commands: list[str] = []
            buses["daemon"].subscribe(msg.ControlMessage, lambda m: commands.append(m.sender))
            stranger_saw: list[str] = []
            buses["stranger"].subscribe(msg.StatusMessage, lambda m: stranger_saw.append("x"))
            states: list[float] = []  # declared after the stranger's, on purpose (below)
            buses["viewer"].subscribe(msg.StatusMessage, lambda m: states.append(m.time_s))
            barrier = entered["daemon"].declare_queryable(
                "rfqd/q/barrier", lambda query: query.reply("rfqd/q/barrier", b"")
            )
            control = msg.ControlMessage.topic
            await wait_until_async(lambda: buses["operator"].has_subscriber(control)
                        and buses["viewer"].has_subscriber(control)
                        and buses["daemon"].has_subscriber(msg.StatusMessage.topic),
                        "the routes to reach the router")  # fmt: skip
            for role in ("viewer", "stranger", "operator"):
                buses[role].publish(msg.ControlMessage(command="pause", sender=role))
            # The viewer's refused command and then a query, on one link at one priority:
            # once the daemon answers the query, the router has dealt with the command.
            answered = asyncio.Event()
            for _ in range(1500):  # a query with no route yet ends unanswered: ask again
                entered["viewer"].get(
                    "rfqd/q/barrier", lambda reply: loop.call_soon_threadsafe(answered.set),
                    priority=zenoh.Priority.DATA_HIGH,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )  # fmt: skip
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.02):
                        await answered.wait()
                    break
            assert answered.is_set(), "the viewer's query after its command went unanswered"
            # The stranger may send and receive nothing, so nothing of its own can follow
            # its command: the daemon's statuses reach the viewer, declared after the
            # stranger, ten times, and the operator's command arrives, before we look.
            for i in range(1, 1000):
                status = msg.StatusMessage(
                    time_s=float(i), heartbeat=i, mode="explore", evaluations=0, preempted=0,
                    uptime_s=1.0, model_version=0, dropped_messages=0,
                )  # fmt: skip
                buses["daemon"].publish(status)
                if len(states) >= 10 and commands:
                    break
                await asyncio.sleep(0.02)
            barrier.undeclare()
            return commands, states, stranger_saw
        finally:
            for cm in sessions.values():
                cm.__exit__(None, None, None)

    try:
        commands, states, stranger_saw = asyncio.run(main())
    finally:
        router.close()
    assert commands == ["operator"]  # the viewer's and the stranger's were refused
    assert len(states) >= 10  # the viewer reads
    assert stranger_saw == []  # a certificate the policy does not name reads nothing


# --- a deployment, end to end -------------------------------------------------------------------


def _router(port: int) -> subprocess.Popen[str]:
    process = subprocess.Popen(
        [*CLI, "router", "--listen", f"tcp/127.0.0.1:{port}"], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = process.stdout.readline()  # type: ignore[union-attr]
    assert line.startswith("router: zenoh router"), process.stderr.read()  # type: ignore[union-attr]
    return process


def _daemon(name: str, endpoint: str, tmp_path: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, "run", "--speed", "1", "--duration", "600", "--seed", "3",
         "--set", f"run.name='{name}'", "--set", "bus.mode='client'", "--set", "bus.listen=[]",
         "--set", f'bus.connect=["{endpoint}"]', "--run-dir", str(tmp_path / name),
         *SMALL_RUN_FLAGS, *extra],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


class _Heartbeats:
    """Every robot's /status heartbeats a zenoh client sees, with wall arrival times."""

    def __init__(self, endpoint: str) -> None:
        self.seen: list[tuple[str, float, msg.StatusMessage]] = []
        self._session = zenoh.open(zenoh_config(_client(endpoint)))
        self._sub = self._session.declare_subscriber("rfqd/*/status", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        robot = str(sample.key_expr).split("/")[1]
        status = msg.StatusMessage.model_validate_json(sample.payload.to_bytes())
        self.seen.append((robot, time.monotonic(), status))

    def of(self, robot: str, since: float = 0.0) -> list[msg.StatusMessage]:
        return [s for r, t, s in self.seen if r == robot and t >= since]

    def close(self) -> None:
        self._session.close()


@pytest.mark.slow
def test_two_daemons_one_router_one_dies_the_router_restarts(tmp_path: Path) -> None:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = _router(port)
    # Arena "a" learns (its learner a client of the router too); "b" is no-da.
    a = _daemon("arena-a", endpoint, tmp_path, "--variant", "rfqd")
    b = _daemon("arena-b", endpoint, tmp_path, "--variant", "no-da")
    heartbeats = _Heartbeats(endpoint)
    try:
        wait_until(lambda: heartbeats.of("arena-a") and heartbeats.of("arena-b"),
              "both daemons' /status through the router", 60)  # fmt: skip
        client = BusConfig(mode="client", listen=(), connect=(endpoint,))
        wait_until(lambda: list_robots(client) == ["arena-a", "arena-b"], "both listed", 60)
        wait_until(lambda: any(s.learner == "ready" for s in heartbeats.of("arena-a")),
              "arena-a's learner up through the router", 60)  # fmt: skip
        a.send_signal(signal.SIGKILL)  # one robot stops: the other goes on
        a.wait(10)
        killed_at = time.monotonic()
        wait_until(lambda: len(heartbeats.of("arena-b", since=killed_at)) >= 2,
              "arena-b going on after arena-a died", 60)  # fmt: skip
        router.terminate()  # the router restarts: everyone reconnects
        router.wait(10)
        router = _router(port)
        restarted_at = time.monotonic()
        wait_until(lambda: heartbeats.of("arena-b", since=restarted_at),
              "arena-b heard again after the router restarted", 60)  # fmt: skip
        before = heartbeats.of("arena-b", since=restarted_at)[0].heartbeat
        wait_until(lambda: heartbeats.of("arena-b")[-1].heartbeat > before + 1,
              "arena-b's run continuing", 60)  # fmt: skip
        wait_until(lambda: list_robots(client) == ["arena-b"], "arena-b alone listed", 60)
    finally:
        heartbeats.close()
        for process in (a, b):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in (a, b):
            process.wait(30)
        router.terminate()
        router.wait(10)
    assert b.returncode == 0, b.stderr.read()  # type: ignore[union-attr]
    # Each daemon records locally: the router's restart lost nothing of b's recording.
    from replay.integrity import check_run

    found = check_run(tmp_path / "arena-b")
    assert found.problems == []
