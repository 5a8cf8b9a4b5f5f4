"""Harnesses: grids of runs (the paper's table, variants, fleets), read from their folders."""
