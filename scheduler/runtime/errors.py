"""The runtime's startup error, apart from the runtime: the CLI catches it without
importing zenoh (``rfqd-rt --help`` stays quick)."""

from __future__ import annotations

__all__ = ["BusError"]


class BusError(RuntimeError):
    """The bus could not be opened as configured (one line, naming the setting)."""
