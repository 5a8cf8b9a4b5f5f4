"""The `rfqd-rt` command: one module per command, :func:`main` the entry point."""

from scheduler.cli.main import build_parser, main, parse_duration_s, parse_speed

__all__ = ["build_parser", "main", "parse_duration_s", "parse_speed"]
