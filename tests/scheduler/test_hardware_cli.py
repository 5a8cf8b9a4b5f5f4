"""``rfqd-rt check-hardware`` and ``rfqd-rt run --robot qutee`` against a simulated servo
bus (pty) and a NatNet sender on loopback: the real-robot path end to end."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.simulated_servo_bus import SimulatedServoBus
from replay.run_directory import read_metrics
from rfqd_rt.config import QUTEE_SERVO_IDS
from scheduler.cli import main
from tests.helpers import ANY_PORT
from tests.natnet_sender import StreamingSender

IDS = list(QUTEE_SERVO_IDS)


@pytest.fixture
def world():  # type: ignore[no-untyped-def]
    with SimulatedServoBus(IDS) as bus:
        sender = StreamingSender()
        try:
            yield bus, sender
        finally:
            sender.close()


def wiring(bus: SimulatedServoBus, sender: StreamingSender) -> list[str]:
    return [
        "--set", f"servos.port='{bus.port}'",
        "--set", f"tracker.command_port={sender.command_port}",
        "--set", "servos.timeout_ms=250", "--set", "robot.stand_s=0.3",
    ]  # fmt: skip


def test_check_hardware_dry_run_reports_everything_and_moves_nothing(world, capsys) -> None:
    bus, sender = world
    assert main(["check-hardware", "--dry-run", "--frames", "20", *wiring(bus, sender)]) == 0
    out = capsys.readouterr().out
    assert out.count("model 1200 firmware 52 hardware ok") == 12
    assert "id  43 leg4_wrist" in out
    assert "dry run: nothing moved" in out
    assert "20 frames at" in out
    assert "20 tracked (100%)" in out
    assert "last pose: x +0.000 y +0.000 z +0.100 m" in out
    assert out.rstrip().endswith("hardware ready")
    bus.wait_until_idle()
    assert bus.writes == 0


def test_check_hardware_stands_the_robot_then_lets_go(world, capsys) -> None:
    bus, sender = world
    assert main(["check-hardware", "--frames", "5", *wiring(bus, sender)]) == 0
    assert (
        "stood (torque on, neutral pose, torque off): worst joint 0.000 rad"
        in capsys.readouterr().out
    )
    bus.wait_until_idle()
    assert bus.writes > 0
    assert not any(bus.torque(i) for i in IDS)


def test_check_hardware_lists_the_problems(capsys) -> None:
    with SimulatedServoBus(IDS[:-1]) as bus:
        # One attempt of 250 ms per servo: the eleven present answer within it even on a
        # loaded machine (10 ms, the default, left no margin), the missing one costs 250 ms.
        code = main(["check-hardware", "--dry-run", "--set", f"servos.port='{bus.port}'",
                     "--set", "servos.retries=0", "--set", "servos.timeout_ms=250",
                     "--set", "tracker.command_port=9",
                     "--set", "tracker.connect_timeout_s=0.3"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 2
    assert "id  43 leg4_wrist      no answer" in captured.out
    assert "problem: servos [43] did not answer a ping" in captured.err
    assert "leg4_wrist (11 of 12 did)" in captured.err
    assert "problem: no NatNet server answered at 127.0.0.1:9" in captured.err


def test_run_on_the_real_robot_path(world, tmp_path: Path, capsys) -> None:
    bus, sender = world
    run_dir = tmp_path / "run"
    code = main([
        "run", "--robot", "qutee", "--variant", "random", "--evaluations", "2",
        "--run-dir", str(run_dir), *ANY_PORT, "--set", "controller.execution_s=0.3",
        # A safety stop ends the run instead of halting for an operator: a test never hangs.
        "--set", "watchdog.on_safety_stop=end",
        *wiring(bus, sender),
    ])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    assert "servos: 12 XL330" in out
    assert "NatNet 4.1" in out
    assert "stopped after 2 evaluations: evaluation budget reached" in out
    assert [r["episode"] for r in read_metrics(run_dir / "metrics.csv")] == ["0", "1"]
    bus.wait_until_idle()
    assert not any(bus.torque(i) for i in IDS)  # torque off at the end


def test_a_bus_that_is_not_the_qutee_refuses_to_run(tmp_path: Path, capsys) -> None:
    with SimulatedServoBus(IDS, model_number=1060) as bus:
        code = main(["run", "--robot", "qutee", "--run-dir", str(tmp_path / "r"), *ANY_PORT,
                     "--set", f"servos.port='{bus.port}'"])  # fmt: skip
        bus.wait_until_idle()
        assert bus.writes == 0
    assert code == 2
    assert (
        "rfqd-rt: error: wrong servo models (all 12 servos report model 1060): "
        "servos.model_number is 1200" in capsys.readouterr().err
    )


def test_a_run_with_no_mocap_frames_is_one_line(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """As a real user first meets it: the servos answer, the zenoh mocap source gets no
    frame (no bridge publishing): one line, exit status 2, no traceback, torque off."""
    with SimulatedServoBus(IDS) as bus:
        code = main([
            "run", "--robot", "qutee", "--variant", "random", "--evaluations", "1",
            "--run-dir", str(tmp_path / "run"), *ANY_PORT, "--set", f"servos.port='{bus.port}'",
            "--set", "servos.timeout_ms=250", "--set", "robot.stand_s=0.3",
            "--set", "tracker.source='zenoh'",
        ])  # fmt: skip
        bus.wait_until_idle()
        torque = [bus.torque(i) for i in IDS]
    err = capsys.readouterr().err
    assert code == 2
    lines = [line for line in err.splitlines() if line.startswith("rfqd-rt: error:")]
    assert len(lines) == 1, err
    assert "no motion-capture frame" in lines[0]
    assert "Traceback" not in err
    assert not any(torque)
