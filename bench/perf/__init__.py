"""Performance: what the loop, the bus, the recorder, the model and the process cost."""
