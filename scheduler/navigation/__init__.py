"""`rfqd-rt navigate`: a run's repertoire walked through a maze (A* and RTE), trial by trial."""
