"""The learner's results, authenticated per session: an HMAC-SHA256 with a key the daemon
hands to the learner it spawns (through the process's start, never the bus), or that an
operator gives a remote learner and its daemon alike (``learner.key_file``, ``rfqd-rt
learner --key-file``).

Anyone who reads ``learner/job`` learns the live session id, and could answer a job with a
result of its own; without the key, its MAC does not match and the daemon drops it (and
counts it). TLS keeps others from reading the bus at all, and zenoh's access control from
publishing on the learner's keys (docs/deployment.md); the MAC holds even on a bus where
both are off, and against a process that may publish there but is not the learner.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from pathlib import Path

from pydantic import BaseModel

__all__ = ["KEY_BYTES", "load_key", "new_key", "seal", "sign", "unseal", "verify", "write_key"]

KEY_BYTES = 32
TAG_BYTES = 32  # an HMAC-SHA256


def new_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def load_key(path: Path) -> bytes:
    """The key in ``path``: 64 hex digits (what :func:`write_key` writes).

    Raises:
        ValueError: the file is missing, unreadable or not a key (one line).
    """
    try:
        text = Path(path).read_text(encoding="ascii").strip()
        key = bytes.fromhex(text)
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ValueError(f"learner key {path}: not a key file ({err})") from None
    if len(key) != KEY_BYTES:
        raise ValueError(f"learner key {path}: {len(key)} bytes, need {KEY_BYTES} (64 hex digits)")
    return key


def write_key(path: Path) -> bytes:
    """A new key written to ``path``, readable by its owner only."""
    key = new_key()
    Path(path).touch(mode=0o600)
    Path(path).write_text(key.hex() + "\n", encoding="ascii")
    return key


def _body(message: BaseModel) -> bytes:
    return message.model_dump_json(exclude={"mac"}).encode()


def sign(key: bytes, message: BaseModel) -> str:
    """The MAC of ``message`` (every field but ``mac``) as hex."""
    return hmac.new(key, _body(message), hashlib.sha256).hexdigest()


def verify(key: bytes, message: BaseModel) -> bool:
    mac = getattr(message, "mac", None)
    return isinstance(mac, str) and hmac.compare_digest(mac, sign(key, message))


def seal(key: bytes, payload: bytes) -> bytes:
    """A binary payload with its MAC in front."""
    return hmac.new(key, payload, hashlib.sha256).digest() + payload


def unseal(key: bytes, data: bytes) -> bytes | None:
    """The payload :func:`seal` sealed, or None if its MAC does not match."""
    tag, payload = data[:TAG_BYTES], data[TAG_BYTES:]
    good = hmac.new(key, payload, hashlib.sha256).digest()
    return payload if len(data) > TAG_BYTES and hmac.compare_digest(tag, good) else None
