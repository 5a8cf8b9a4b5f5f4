"""The drivers' error, apart from the drivers: the CLI catches it without importing them."""

from __future__ import annotations

__all__ = ["DriverError"]


class DriverError(RuntimeError):
    """The driver could not command or read the robot after its own retries (a servo that
    stopped answering, a hardware error bit, a lost serial port). The runtime stops the
    robot and halts learning; the message names what failed."""
