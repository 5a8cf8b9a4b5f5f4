"""Shared fixtures: data from the simulated robot, collected once per test session.

Shared constants and helpers that are not fixtures live in ``tests/helpers.py``."""

from __future__ import annotations

import pytest

from rfqd_rt.model import Transitions
from tests.helpers import ANY_PORT, collect_transitions


@pytest.fixture(scope="session")
def robot_transitions() -> Transitions:
    """600 model transitions (12 executions of 5 s) of the simulated Qutee."""
    return collect_transitions(12, seed=11)


@pytest.fixture
def run_flags(tmp_path) -> list[str]:
    """Flags that keep a CLI run to itself: its own port, its run folders under tmp_path."""
    return [*ANY_PORT, "--set", f"recording.root='{tmp_path / 'runs'}'"]
