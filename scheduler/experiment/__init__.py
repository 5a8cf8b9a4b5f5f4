"""Experiments as files, run on Dask: the grid of cells, each an `rfqd-rt run`."""
