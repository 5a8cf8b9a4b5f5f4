"""The live view of an experiment: one line per cell (its state, simulated hours against
the budget, evaluations, QD score, and the wall time left at its pace), read from the
experiment's folder, so it shows cells running on any worker that shares it."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from scheduler.experiment.cell import read_record
from scheduler.experiment.spec import ExperimentSpec

__all__ = ["LiveView", "last_row"]


def last_row(metrics: Path) -> dict[str, str] | None:
    """The last whole row of a run's ``metrics.csv`` (None: no row yet). Reads the header
    and the last few kilobytes: the file grows for hours."""
    try:
        with metrics.open("rb") as f:
            header = f.readline().decode().strip().split(",")
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 8192))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines[1:] if len(lines) > 1 else []):
        row = line.split(",")
        if len(row) == len(header):
            return dict(zip(header, row, strict=True))
    return None


class LiveView:
    """Prints every cell's progress when asked (:meth:`show`)."""

    def __init__(self, out: Path, spec: ExperimentSpec, cells: Sequence[str], *,
                 stream: TextIO) -> None:  # fmt: skip
        self.out, self.spec, self.cells, self.stream = out, spec, list(cells), stream
        self._first: dict[str, tuple[float, float]] = {}  # wall, simulated when first seen

    def line(self, name: str, now_s: float) -> str:
        record = read_record(self.out, name)
        status = record.get("status", "pending")
        row = last_row(self.out / "cells" / name / "metrics.csv")
        if row is None:
            return f"{name}: {status}"
        run_s, evaluations = float(row["run_time_s"]), int(row["evaluations"])
        text = f"{name}: {status}, {run_s / 3600:.2f} h simulated"
        if self.spec.hours > 0:
            text += f" of {self.spec.hours:g} h ({100 * run_s / (self.spec.hours * 3600):.0f} %)"
        text += f", {evaluations} evaluations, QD score {float(row['qd_score']):.1f}"
        if status != "running":
            return text
        wall0, run0 = self._first.setdefault(name, (now_s, run_s))
        pace = (run_s - run0) / (now_s - wall0) if now_s - wall0 >= 30 else 0.0
        if pace > 0 and self.spec.hours > 0:
            left_min = max(0.0, self.spec.hours * 3600 - run_s) / pace / 60
            text += f"; {pace:.2f}x real time, about {left_min:.0f} min left"
        return text

    def show(self) -> None:
        now = time.monotonic()
        lines = [self.line(name, now) for name in self.cells]
        print("\n".join(f"  {line}" for line in lines), file=self.stream, flush=True)
