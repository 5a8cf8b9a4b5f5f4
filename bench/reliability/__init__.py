"""Reliability: kills and resumes (chaos), long runs (soak)."""
