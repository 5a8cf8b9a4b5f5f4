"""The learner protocol and the bus's topic registry: jobs, outcomes, binary payloads and
their conversions to and from the algorithm's types. Below everything that speaks it."""
