"""The world: the simulated Qutee and its mocap, and (later) the Dynamixel bus and mocap clients."""
