"""Feature keys shared with LeRobot (same names, so adapters stay thin)."""

STATE = "observation.state"
ENV_STATE = "observation.environment_state"
IMAGES_PREFIX = "observation.images."
TASK = "task"
ACTION = "action"
OBSERVED_STATE = "observation.state_observed"
"""Set by the engine when it conditions on a rolled-forward state: the state measured with
the images. A policy whose prompt carried the measured state in training (pi0.5 with a state
projection) reads it; every other policy ignores it."""
