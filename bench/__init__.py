"""Benchmarks, diagnostics and harnesses: scripts that print figures, never pass or fail.

Run one from the repository's root as a module: ``python -m bench.perf.sim_speed``.
"""
