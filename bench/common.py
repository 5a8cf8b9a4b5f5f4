"""What every bench script shares: the repository's root, the `rfqd-rt` command as a
subprocess, and one argument parser builder.

A script is run from the root as a module (``python -m bench.perf.sim_speed``), so the
project's packages and the scripts' siblings import without touching ``sys.path``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["CLI", "ROOT", "argument_parser", "cli_of", "commit_of", "config_overrides"]

ROOT = Path(__file__).resolve().parents[1]
CLI = (sys.executable, "-m", "scheduler.cli")  # `rfqd-rt`, in this interpreter


def argument_parser(doc: str | None, *, overrides: bool = False) -> argparse.ArgumentParser:
    """A parser whose description is the first line of the script's docstring; with
    ``overrides``, it takes ``--set SECTION.KEY=VALUE`` (repeatable) as the CLI does."""
    parser = argparse.ArgumentParser(description=(doc or "").strip().splitlines()[0])
    if overrides:
        parser.add_argument(
            "--set", dest="overrides", action="append", default=[],
            metavar="SECTION.KEY=VALUE", help="override a config key (repeatable)",
        )  # fmt: skip
    return parser


def config_overrides(overrides: Sequence[str]) -> list[str]:
    """``--set`` arguments for an `rfqd-rt` subprocess from a parser's ``overrides``."""
    return [arg for override in overrides for arg in ("--set", override)]


def cli_of(repo: Path) -> list[str]:
    """`rfqd-rt` of another checkout ``repo``, in its own ``.venv`` if it has one (run it
    with ``cwd=repo``): to measure a commit before a change beside this one."""
    python = repo / ".venv" / "bin" / "python"
    return [str(python if python.exists() else sys.executable), "-m", "scheduler.cli"]


def commit_of(repo: Path) -> str:
    """``repo``'s short commit, ``-dirty`` when its work tree has changes."""
    done = subprocess.run(["git", "-C", str(repo), "describe", "--always", "--dirty"],
                          capture_output=True, text=True)  # fmt: skip
    return done.stdout.strip() or "unknown"
