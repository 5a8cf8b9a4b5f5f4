"""Beyond one robot on one machine: zenoh's router (`rfqd-rt router`) and a fleet of
simulated robots sharing one learner (`rfqd-rt fleet`)."""
