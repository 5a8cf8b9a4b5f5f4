"""Is a run the same before and after a change? One `rfqd-rt run` in two checkouts.

Runs the same command (a seeded run at ``--speed max``, default RF-QD, 60 evaluations)
in ``--before`` and ``--after`` (default: this checkout), each in its own interpreter, and
compares their ``metrics.csv`` byte for byte: the check that a refactor changed no
behaviour. Prints a markdown record (``--out`` writes it too); exits 1 when they differ.

    python -m bench.reliability.same_run --before /path/to/old/checkout \\
        [--after .] [--evaluations 60] [--seed 0] [--variant rfqd] [--out FILE]
"""

from __future__ import annotations

import datetime as dt
import hashlib
import shlex
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, argument_parser, cli_of, commit_of


def run_metrics(repo: Path, run_args: list[str], run_dir: Path) -> tuple[bytes, float]:
    """``metrics.csv`` of ``rfqd-rt run RUN_ARGS`` in ``repo``, and its wall seconds."""
    print(f"{repo}: run {shlex.join(run_args)} ...", file=sys.stderr, flush=True)
    started = time.perf_counter()
    done = subprocess.run([*cli_of(repo), "run", *run_args, "--run-dir", str(run_dir)],
                          cwd=repo, capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"{repo}: run failed ({done.returncode}): {done.stderr[-800:]}")
    return (run_dir / "metrics.csv").read_bytes(), time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    parser = argument_parser(__doc__)
    parser.add_argument("--before", type=Path, required=True, help="the checkout before")
    parser.add_argument("--after", type=Path, default=ROOT, help="the checkout after (this)")
    parser.add_argument("--evaluations", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variant", default="rfqd")
    parser.add_argument("--out", type=Path, help="also write the record here")
    args = parser.parse_args(argv)
    if args.evaluations < 1:
        parser.error(f"--evaluations {args.evaluations}: must be at least 1")
    run_args = ["--variant", args.variant, "--seed", str(args.seed), "--speed", "max",
                "--evaluations", str(args.evaluations), "--set", "bus.listen=[]"]  # fmt: skip
    repos = {"before": args.before.resolve(), "after": args.after.resolve()}
    commits = {side: commit_of(repo) for side, repo in repos.items()}  # as they start
    with tempfile.TemporaryDirectory() as tmp:
        runs = {side: run_metrics(repo, run_args, Path(tmp) / side)
                for side, repo in repos.items()}  # fmt: skip
    same = runs["before"][0] == runs["after"][0]
    command = "python -m bench.reliability.same_run " + shlex.join(argv or sys.argv[1:])
    rows = [
        f"| {side} | {commits[side]} | {len(data.splitlines()) - 1} | "
        f"{hashlib.sha256(data).hexdigest()[:16]} | {wall_s:.0f} |"
        for side, (data, wall_s) in runs.items()
    ]
    text = "\n".join([
        "# The same run before and after a change",
        "",
        "| | |",
        "|---|---|",
        f"| date | {dt.date.today().isoformat()} |",
        f"| command | `{command.strip()}` |",
        f"| commit | {commits['before']} (before), {commits['after']} (after) |",
        f"| host | {socket.gethostname()} |",
        "",
        f"`rfqd-rt run {shlex.join(run_args)}` in each checkout.",
        "",
        "| side | commit | metrics.csv rows | sha256 (first 16) | wall s |",
        "|---|---|---:|---|---:|",
        *rows,
        "",
        f"**{'byte-identical' if same else 'DIFFERENT'}**",
    ]) + "\n"  # fmt: skip
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text)
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
