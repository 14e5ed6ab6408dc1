"""Feature keys shared with LeRobot (same names, so adapters stay thin)."""

STATE = "observation.state"
ENV_STATE = "observation.environment_state"
IMAGES_PREFIX = "observation.images."
TASK = "task"
ACTION = "action"
