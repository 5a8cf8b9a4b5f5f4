"""The runtime's startup errors, apart from the runtime: the CLI catches them without
importing zenoh or torch (``rfqd-rt --help`` stays quick)."""

from __future__ import annotations

__all__ = ["BusError", "StartupError"]


class StartupError(RuntimeError):
    """A run could not start as configured (one line: what is missing and what to check)."""


class BusError(StartupError):
    """The bus could not be opened as configured (one line, naming the setting)."""
