"""Replay buffer, MCAP recordings, checkpoints, run folders and their integrity, reports."""
