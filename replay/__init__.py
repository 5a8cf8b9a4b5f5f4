"""Replay buffer, recordings, checkpoints and reports (filled in by later issues)."""
