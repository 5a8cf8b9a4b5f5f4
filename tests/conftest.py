"""Shared fixtures: data from the simulated robot, collected once per test session.

Shared constants and helpers that are not fixtures live in ``tests/helpers.py``."""

from __future__ import annotations

import os

import pytest
import torch

from rfqd_rt.model import Transitions
from tests.helpers import ANY_PORT, collect_transitions


def pytest_configure(config: pytest.Config) -> None:
    """Share the cores among the test processes: each xdist worker (``make test`` runs one
    per core) and the daemons its tests start get cores / workers torch threads.

    torch's default is a thread per core in every process, and threads that outnumber the
    cores spin against each other: a training of ``test_model``'s took 3.2 s on 1 thread and
    87 s on 2 while the other core was busy (2026-12-24, this 2-core machine).
    """
    if "PYTEST_XDIST_WORKER" not in os.environ and getattr(config.option, "numprocesses", 0):
        return  # the xdist controller runs no test; its workers would inherit its setting
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    threads = max(1, (os.cpu_count() or 1) // workers)
    torch.set_num_threads(threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))  # the daemons tests start


@pytest.fixture(scope="session")
def robot_transitions() -> Transitions:
    """600 model transitions (12 executions of 5 s) of the simulated Qutee."""
    return collect_transitions(12, seed=11)


@pytest.fixture
def run_flags(tmp_path) -> list[str]:
    """Flags that keep a CLI run to itself: its own port, its run folders under tmp_path."""
    return [*ANY_PORT, "--set", f"recording.root='{tmp_path / 'runs'}'"]
