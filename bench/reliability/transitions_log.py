"""The transitions log's size after a run longer than the replay buffer keeps.

Runs ``rfqd-rt run`` as a user does (MAP-Elites: no model, so 1,000 evaluations take
minutes, and every variant records the same log; zones wide enough that only the budget
ends it) with a small ``model.buffer_capacity``,
once per ``--repo`` checkout (default: this one; give another's root to compare a
commit before a change), and prints a markdown record: the rows the buffer keeps, the
rows and bytes of the transitions log (``checkpoint/transitions*.f64``), and the
checkpoint folder's bytes. A row is one transition in float64: its execution's index,
the state, the action and the next state (the same layout before and after 2026-12-25).

    python -m bench.reliability.transitions_log [--evaluations 1000] [--capacity 20000 ...] \
        [--repo /path/to/other/checkout ...] [--out docs/results/DATE-transitions-log.md]
"""

from __future__ import annotations

import datetime as dt
import shlex
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from bench.common import ROOT, argument_parser, cli_of, commit_of
from replay.run_directory import read_metrics
from rfqd_rt.state import STATE_DIM
from rfqd_rt.transitions import ACTION_DIM

BYTES_PER_ROW = 8 * (1 + STATE_DIM + ACTION_DIM + STATE_DIM)  # replay.checkpoint's row


@dataclass(frozen=True)
class LogSize:
    """What one run left in its checkpoint folder."""

    repo: str
    commit: str
    evaluations: int
    capacity: int
    seed: int
    log_bytes: int
    checkpoint_bytes: int
    wall_s: float


def measure(repo: Path, *, evaluations: int, capacity: int, seed: int) -> LogSize:
    """One run of ``repo``'s own CLI, in its own interpreter if it has a ``.venv``."""
    commit = commit_of(repo)  # as it starts
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        command = [
            *cli_of(repo), "run",
            "--variant", "map-elites", "--speed", "max", "--seed", str(seed),
            "--evaluations", str(evaluations), "--run-dir", str(run_dir),
            "--set", f"model.buffer_capacity={capacity}",
            # Wide zones: nothing but the budget ends the run (MAP-Elites never recovers).
            "--set", "zones.exploration_radius_m=50", "--set", "zones.recovery_radius_m=100",
            "--set", "bus.listen=[]",  # no port: beside a daemon or a test, nothing clashes
        ]  # fmt: skip
        print(f"{repo}: {evaluations} evaluations ...", file=sys.stderr, flush=True)
        started = time.perf_counter()
        done = subprocess.run(command, cwd=repo, capture_output=True, text=True)
        wall_s = time.perf_counter() - started
        if done.returncode != 0:
            raise SystemExit(f"{repo}: run failed ({done.returncode}): {done.stderr[-800:]}")
        rows = read_metrics(run_dir / "metrics.csv")
        made = int(rows[-1]["evaluations"]) if rows else 0
        if made < evaluations:
            raise SystemExit(f"{repo}: the run ended after {made} of {evaluations} evaluations")
        checkpoint = run_dir / "checkpoint"
        logs = list(checkpoint.glob("transitions*.f64"))
        return LogSize(
            repo=str(repo), commit=commit, evaluations=evaluations, capacity=capacity,
            seed=seed,
            log_bytes=sum(p.stat().st_size for p in logs),
            checkpoint_bytes=sum(p.stat().st_size for p in checkpoint.rglob("*") if p.is_file()),
            wall_s=wall_s,
        )  # fmt: skip


def record(sizes: list[LogSize], *, command: str) -> str:
    """The markdown record of ``sizes`` (one row per checkout)."""
    megabytes = 1e6
    lines = [
        "# The transitions log after a run longer than the buffer keeps",
        "",
        "| | |",
        "|---|---|",
        f"| date | {dt.date.today().isoformat()} |",
        f"| command | `{command}` |",
        f"| commit | {', '.join(sorted({f'{s.commit} ({s.repo})' for s in sizes}))} |",
        f"| host | {socket.gethostname()} |",
        "",
        f"MAP-Elites at `--speed max`, seed {sizes[0].seed if sizes else 0}; the buffer keeps "
        f"`model.buffer_capacity` rows. A row is {BYTES_PER_ROW} bytes. Wall seconds are "
        "each run's as it ran, beside whatever else the host ran: not a speed measurement.",
        "",
        "| commit | buffer rows | evaluations | log rows | log MB | log / buffer | "
        "checkpoint MB | wall s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in sizes:
        rows = s.log_bytes // BYTES_PER_ROW
        lines.append(
            f"| {s.commit} | {s.capacity} | {s.evaluations} | {rows} | "
            f"{s.log_bytes / megabytes:.1f} | {rows / s.capacity:.2f} | "
            f"{s.checkpoint_bytes / megabytes:.1f} | {s.wall_s:.0f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argument_parser(__doc__)
    parser.add_argument("--evaluations", type=int, default=1000)
    parser.add_argument("--capacity", type=int, action="append", default=[],
                        help="model.buffer_capacity (repeatable; default 20000)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repo", type=Path, action="append", default=[],
                        help="a checkout to run (repeatable; default: this one)")  # fmt: skip
    parser.add_argument("--out", type=Path, help="also write the record here")
    args = parser.parse_args(argv)
    capacities = args.capacity or [20_000]
    if args.evaluations < 1 or min(capacities) < 1:
        parser.error("--evaluations and --capacity: must be at least 1")
    repos = [r.resolve() for r in args.repo] or [ROOT]
    sizes = [measure(r, evaluations=args.evaluations, capacity=c, seed=args.seed)
             for c in capacities for r in repos]  # fmt: skip
    command = "python -m bench.reliability.transitions_log " + shlex.join(argv or sys.argv[1:])
    text = record(sizes, command=command.strip())
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
