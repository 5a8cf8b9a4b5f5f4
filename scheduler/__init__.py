"""The asyncio runtime: simulated clock, zenoh bus, session, learner node, daemon, command line."""
