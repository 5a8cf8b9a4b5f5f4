"""The world: the simulated Qutee and its mocap, the Dynamixel bus, NatNet and zenoh mocap."""
