"""The paper's ideas, one file each, in pure numpy/torch (no LeRobot)."""
