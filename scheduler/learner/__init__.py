"""The learner: the daemon's client (schedules, simulated cost, loss), the node that trains
and imagines (`rfqd-rt learner`), what it serves from, its roster and its cost timing."""
