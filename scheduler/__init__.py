"""The asyncio runtime: clock, session, command line (and later the zenoh bus and the daemon)."""
