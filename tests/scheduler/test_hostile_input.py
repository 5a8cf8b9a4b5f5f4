"""Hostile payloads on every key the daemon or the learner subscribes to.

Property-based (hypothesis) at the decoders, which every remote payload passes through: a
message type's JSON validation, the learner's binary blobs, the mocap bridge's frames; each
raises only the error its caller counts and drops. Then end to end: a run sprayed with
hostile payloads on all those keys records the same numbers as the same run without them,
and counts them on ``/status``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pydantic
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.zenoh_mocap import TrackedPose
from replay.mcap_file import read_recording
from replay.tensor_tree import dumps_tree
from rfqd_rt import messages as msg
from scheduler.protocol import learner as proto
from scheduler.protocol import payloads as lp
from tests.helpers import DATA, ROOT, SMALL_RUN_FLAGS, free_tcp_endpoint

# Every JSON message type a remote session can send to the daemon or the learner.
SUBSCRIBED = [
    msg.ControlMessage, proto.LearnerJobMessage, msg.TransitionsMessage,
    proto.LearnerResultMessage, proto.LearnerProgressMessage, proto.LearnerStatusMessage,
]  # fmt: skip

json_scalars = st.none() | st.booleans() | st.integers() | st.text(max_size=20) | st.floats()
json_values = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner),
    max_leaves=30,
)


def _bad_field_values(message_type: type[pydantic.BaseModel]) -> st.SearchStrategy[dict]:
    """Objects with the type's own field names, holding anything."""
    names = sorted(message_type.model_fields)
    return st.dictionaries(st.sampled_from(names), json_values, min_size=1)


hostile_bytes = st.one_of(
    st.binary(max_size=2000),
    json_values.map(lambda v: json.dumps(v, allow_nan=True).encode()),
    st.integers(1, 200_000).map(lambda n: b"[" * n + b"]" * n),  # deep nesting
    # Huge arrays: up to 20,000 rows (about 3 MB, three times bus.max_message_bytes; larger
    # ones took most of the suite's decoding time and test nothing more).
    st.integers(1, 20_000).map(lambda n: json.dumps({"states": [[0.0] * 37] * n}).encode()),
    st.sampled_from([b"NaN", b'{"time_s": NaN}', b'{"command": "stop", "extra": 1}', b"\xff"]),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(payload=hostile_bytes, message_type=st.sampled_from([*SUBSCRIBED, TrackedPose]))
def test_json_decoders_raise_only_the_counted_error(
    payload: bytes, message_type: type[pydantic.BaseModel]
) -> None:
    # A ValidationError is what the bus and the mocap bridge count and drop; anything
    # else would reach a task.
    with contextlib.suppress(pydantic.ValidationError):
        message_type.model_validate_json(payload)


@settings(max_examples=200, deadline=None)
@given(data=st.data(), message_type=st.sampled_from([*SUBSCRIBED, TrackedPose]))
def test_a_message_with_its_own_field_names_but_wrong_values_is_rejected_or_finite(
    data: st.DataObject, message_type: type[pydantic.BaseModel]
) -> None:
    fields = data.draw(_bad_field_values(message_type))
    try:
        message = message_type.model_validate_json(json.dumps(fields, allow_nan=True))
    except pydantic.ValidationError:
        return
    # Accepted: then nothing in it is NaN or infinite (no NaN smuggled in).
    for value in _numbers(message.model_dump()):
        assert math.isfinite(value)


def _numbers(value: object):  # type: ignore[no-untyped-def]
    if isinstance(value, float):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _numbers(v)
    elif isinstance(value, list | tuple):
        for v in value:
            yield from _numbers(v)


trees = st.recursive(
    st.builds(np.asarray, st.lists(st.floats(allow_nan=True), max_size=8))
    | st.integers(-5, 5)
    | st.text(max_size=5),
    lambda inner: st.dictionaries(
        st.sampled_from(["data", "tree", "ids", "genotypes", "archive", "buffer", "x"]), inner
    ),
    max_leaves=12,
)
metas = st.fixed_dictionaries(
    {"kind": st.sampled_from(["sync", "weights", "state", "candidates", "other"])},
    optional={
        "session": st.text(max_size=4), "seq": st.text(max_size=4),
        "model_version": st.text(max_size=3), "archive_size": st.text(max_size=3),
    },
)  # fmt: skip
blobs = st.binary(max_size=3000) | st.builds(
    lambda tree, meta: dumps_tree({"tree": tree}, meta), trees, metas
)


@settings(max_examples=300, deadline=None)
@given(payload=blobs)
def test_binary_decoders_raise_only_value_error(payload: bytes) -> None:
    for decode in (
        lp.unpack_sync,
        lambda p: lp.unpack_tagged("weights", p),
        lambda p: lp.unpack_tagged("state", p),
        lp.unpack_candidates,
    ):
        # ValueError is counted and dropped by the learner node and the learner client.
        with contextlib.suppress(ValueError):
            decode(payload)


# -- end to end -------------------------------------------------------------------------------

SMALL = SMALL_RUN_FLAGS

KEYS = [
    "control", "learner/job", "learner/transitions", "learner/sync", "learner/result",
    "learner/progress", "learner/status", "learner/weights", "learner/state",
    "learner/candidates", "mocap/pose",
]  # fmt: skip

SPRAY = [
    b"", b"not json", b"{", b"null", b"[]", b"NaN", b"\xff\xfe\x00",
    b'{"command": 5}', b'{"command": "explode"}', b'{"command": "stop", "sender": NaN}',
    b"[" * 500 + b"]" * 500,
    json.dumps({"session": "x", "seq": -1, "job": {"kind": "train"}}).encode(),
    json.dumps({"episode": 0, "states": [[float("nan")] * 37]}).encode(),
    dumps_tree({"tree": {"data": np.zeros(3)}}, {"kind": "sync"}),
    dumps_tree({"tree": {"data": np.zeros(3)}}, {"kind": "weights", "session": "?", "seq": "1"}),
    os.urandom(4096),
    # The big ones, last (sent every fifth round): 3 MB of transitions, 200 kB of nesting.
    json.dumps({"states": [[0.0] * 37] * 20_000}).encode(),
    b"[" * 100_000 + b"]" * 100_000,
    dumps_tree({"tree": {"data": np.zeros(100_000)}}, {"kind": "candidates"}),
    os.urandom(1_000_000),
]  # fmt: skip
HUGE = json.dumps({"command": "pause", "sender": "x" * 10_000_000}).encode()


# Long enough that the learner, up from about the 4th evaluation, lives through several of
# its 1 s status heartbeats and the sprayer's 0.5 s rounds on an idle machine: with 6 the
# run ended about a second after the learner came up (3.1 s in all, 2026-12-24), so the one
# status it published predated the spray, and the learner's count was read as 0. A slower
# or loaded machine only gives the learner more heartbeats.
SPRAYED_EVALUATIONS = 20


def _run(run_dir: Path, endpoint: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "scheduler.cli", "run", "--speed", "max", "--seed", "6",
         "--evaluations", str(SPRAYED_EVALUATIONS), "--run-dir", str(run_dir), *SMALL,
         "--set", f'bus.listen=["{endpoint}"]'],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


def _spray(endpoint: str, until: threading.Event, sent: list[int]) -> None:
    from rfqd_rt.config import BusConfig
    from scheduler.runtime.bus import BusError, open_zenoh
    from scheduler.tools.monitor import client_bus_config

    # A zenoh client: the daemon's peer routes what it sends to the learner as well.
    bus = dataclasses.replace(client_bus_config(BusConfig(), [endpoint]), mode="client")
    while not until.wait(0.2):  # a client cannot open before the daemon listens
        try:
            with open_zenoh(bus) as session:
                _spray_on(session, until, sent)
            return
        except BusError:
            continue


def _forged(job: bytes) -> bytes | None:
    """A result for ``job`` (a learner/job payload) with its live session and number, as
    anyone who reads learner/job could make it: an error asking for a resync, which would
    change the run if the daemon took it."""
    from scheduler.protocol import learner as proto

    try:
        message = proto.LearnerJobMessage.model_validate_json(job)
    except ValueError:
        return None
    forged = proto.LearnerResultMessage(
        session=message.session, seq=message.seq, cost_s=0.0, wall_s=0.0,
        result=proto.ErrorOutcome(message="forged", resync=True), mac="0" * 64,
    )  # fmt: skip
    return forged.model_dump_json().encode()


def _spray_on(session, until: threading.Event, sent: list[int]) -> None:  # type: ignore[no-untyped-def]
    publishers = [session.declare_publisher(f"rfqd/qutee/{k}") for k in KEYS]
    results = session.declare_publisher("rfqd/qutee/learner/result")

    def forge(sample) -> None:  # type: ignore[no-untyped-def]
        forged = _forged(sample.payload.to_bytes())
        if forged is not None:
            results.put(forged)
            sent[1] += 1

    jobs = session.declare_subscriber("rfqd/qutee/learner/job", forge)
    rounds = 0
    # Hostile, not a flood: a round of every payload on every key twice a second, the
    # megabytes now and then (a flood is bus.max_backlog_bytes' job, test_bus.py).
    while not until.wait(0.5):
        for publisher in publishers:
            for payload in SPRAY if rounds % 5 == 0 else SPRAY[:-4]:
                publisher.put(payload)
                sent[0] += 1
            if rounds % 10 == 0:
                publisher.put(HUGE)
                sent[0] += 1
        rounds += 1
    jobs.undeclare()


@pytest.mark.slow
def test_a_run_sprayed_with_hostile_payloads_records_the_same_numbers(tmp_path: Path) -> None:
    # The same run without the spray: tests/data/golden/small-rfqd-s6.csv, made by _run
    # (the golden runs' test keeps such files honest: a change of behaviour shows there too).
    endpoint = free_tcp_endpoint()
    sprayed = _run(tmp_path / "sprayed", endpoint)
    stop, sent = threading.Event(), [0, 0]  # hostile payloads, forged results
    sprayer = threading.Thread(target=_spray, args=(endpoint, stop, sent), daemon=True)
    sprayer.start()
    try:
        out, _ = sprayed.communicate(timeout=600)
    finally:
        stop.set()
        sprayer.join(timeout=30)
    assert sprayed.returncode == 0, out[-2000:]
    assert sent[0] > 0
    assert sent[1] > 10  # results forged with the live session id and job number
    clean = (DATA / "golden" / "small-rfqd-s6.csv").read_text()
    assert (tmp_path / "sprayed" / "metrics.csv").read_text() == clean
    recording = read_recording(tmp_path / "sprayed" / "run.mcap", attachments=False)

    def dropped(key: str) -> list[int]:
        return [json.loads(m.data)["dropped_messages"] for m in recording.messages
                if m.key == f"rfqd/qutee/{key}"]  # fmt: skip

    assert dropped("status")[-1] > 0  # the daemon counted what it dropped
    assert max(dropped("learner/status")) > 0  # and so did the learner


def test_the_mocap_bridge_key_drops_and_counts_hostile_payloads_between_real_frames() -> None:
    import asyncio

    import zenoh

    from drivers.zenoh_mocap import ZenohMocap
    from rfqd_rt.config import BusConfig
    from scheduler.runtime.bus import open_zenoh
    from scheduler.tools.monitor import client_bus_config

    endpoint = free_tcp_endpoint()
    identity = [0.0, 0.0, 0.0, 1.0]

    def frame(i: int) -> bytes:
        return json.dumps({"time_s": 1.0 + 0.01 * i, "position_m": [0.01 * i, 0.0, 0.05],
                           "quaternion_xyzw": identity}).encode()  # fmt: skip

    async def main() -> tuple[list[float], int]:
        with (
            open_zenoh(BusConfig(listen=(endpoint,))) as daemon_side,
            open_zenoh(client_bus_config(BusConfig(), [endpoint])) as bridge,
        ):
            mocap = ZenohMocap(daemon_side, "rfqd/qutee/mocap/pose", asyncio.get_running_loop())
            await mocap.start()
            # BLOCK: the 10 MB payload must not make zenoh drop the real frame queued behind it
            # (its default, DROP, did under a loaded machine: 2 full runs of 3); what is tested
            # is the daemon's side.
            publisher = bridge.declare_publisher(
                "rfqd/qutee/mocap/pose", congestion_control=zenoh.CongestionControl.BLOCK
            )
            for _ in range(500):  # until the two sessions have met
                publisher.put(frame(0))
                await asyncio.sleep(0.02)
                if mocap.received:
                    break
            iterator = mocap.frames().__aiter__()
            seen: list[float] = []
            for i in range(1, 6):
                for payload in [*SPRAY, HUGE]:
                    publisher.put(payload)
                publisher.put(frame(i))
                x_m = 0.0
                while x_m == 0.0:  # past the frames sent while the sessions met
                    x_m = (await asyncio.wait_for(iterator.__anext__(), 60)).position_m[0]
                seen.append(x_m)
            await mocap.close()
            return seen, mocap.malformed

    seen, malformed = asyncio.run(main())
    assert seen == pytest.approx([0.01 * i for i in range(1, 6)])  # the real frames, in order
    assert malformed == 5 * (len(SPRAY) + 1)
