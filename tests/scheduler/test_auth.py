"""scheduler.protocol.auth: the learner's results and payloads, signed per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from scheduler.protocol import auth
from scheduler.protocol import learner as proto


def _result(**change: object) -> proto.LearnerResultMessage:
    fields = {"session": "s1", "seq": 3, "cost_s": 0.5, "wall_s": 0.1,
              "result": proto.TellOutcome(archive_size=4)} | change  # fmt: skip
    return proto.LearnerResultMessage(**fields)  # type: ignore[arg-type]


def test_a_signed_result_verifies_and_any_change_or_other_key_does_not() -> None:
    key = auth.new_key()
    signed = _result()
    signed = signed.model_copy(update={"mac": auth.sign(key, signed)})
    back = proto.LearnerResultMessage.model_validate_json(signed.wire)  # over the bus
    assert auth.verify(key, back)
    assert not auth.verify(auth.new_key(), back)
    assert not auth.verify(key, back.model_copy(update={"seq": 4}))
    assert not auth.verify(key, _result())  # unsigned


def test_a_sealed_payload_opens_with_its_key_only() -> None:
    key = auth.new_key()
    sealed = auth.seal(key, b"weights")
    assert auth.unseal(key, sealed) == b"weights"
    assert auth.unseal(auth.new_key(), sealed) is None
    assert auth.unseal(key, sealed[:-1] + b"x") is None
    assert auth.unseal(key, b"short") is None


def test_a_key_file_round_trips_and_a_bad_one_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "learner.key"
    key = auth.write_key(path)
    assert auth.load_key(path) == key
    assert path.stat().st_mode & 0o077 == 0  # its owner's only
    path.write_text("abcd\n")
    with pytest.raises(ValueError, match=r"learner key .*: 2 bytes, need 32"):
        auth.load_key(path)
    path.write_text("not hex\n")
    with pytest.raises(ValueError, match=r"learner key .*: not a key file"):
        auth.load_key(path)
