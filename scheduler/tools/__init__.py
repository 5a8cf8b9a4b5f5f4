"""Processes beside the daemon: the monitor and operator commands, the playback of a
recording onto the bus, and the hardware check."""
