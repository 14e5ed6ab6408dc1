"""The config of the simulated LeRobot robot, registered in LeRobot's robot registry as
``vlash_sim`` (``--robot.type=vlash_sim``).

It lives in its own ``config_*`` module, as LeRobot's plugins do, so that LeRobot's
``make_robot_from_config`` finds the robot class ``VlashSimRobot`` in
`vlash.sim.lerobot_robot` by its naming convention (config class name minus ``Config``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.robots.config import RobotConfig

from vlash.sim.arm import ArmConfig

JOINTS: tuple[str, ...] = ("shoulder", "elbow")
"""The simulated arm's joints: features ``shoulder.pos`` and ``elbow.pos``."""
MOTORS: tuple[str, ...] = tuple(f"{j}.pos" for j in JOINTS)
"""The robot's state and action features (and its teleoperator's actions), in joint order."""


@RobotConfig.register_subclass("vlash_sim")
@dataclass(kw_only=True)
class VlashSimRobotConfig(RobotConfig):
    """A two-joint arm of one `vlash.sim.tasks` task, with a rendered camera."""

    task: str = "reach_jump"
    """The `vlash.sim.tasks` world the arm is in (goalie, catch, whack_a_mole, reach_jump, balance)."""
    camera: str = "top"
    """Camera name: the observation feature ``<camera>`` of shape (image_size, image_size, 3)."""
    image_size: int = 96
    fps: float = 20.0
    """The simulated rate: each `send_action` advances the world by 1 / fps seconds."""
    disturbance: float = 1.0
    """The task's random disturbances (kicks, jumps), 0 for none."""
    seed: int = 0
    drop_frames_every: int = 0
    """Fault knob: every N-th observation (from the N-th on) has no camera frame; 0: never."""
    drop_frames_for: int = 1
    """Fault knob: how many consecutive observations miss their frame each time."""
    max_relative_target: float | None = None
    """The most a joint moves toward its target in one control period (joint units), as
    LeRobot arms name it; None: the simulated arm's speed limit (max_joint_velocity / fps).
    A smaller value clamps each target to the present position ± it, as LeRobot's arms do.
    `vlash run` rolls absolute targets forward under this limit (ActionSpace.max_step)."""
    action_log: Path | None = None
    """A JSON-lines file that gets every action the robot executes, one line each (appended;
    e.g. to check that ``lerobot-replay`` sent a recording's actions exactly)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 16 <= self.image_size <= 512:
            raise ValueError(f"image_size must be in [16, 512], got {self.image_size}")
        if not self.fps > 0:
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if self.max_relative_target is None:
            self.max_relative_target = ArmConfig().max_joint_velocity / self.fps
        elif not self.max_relative_target > 0:
            raise ValueError(f"max_relative_target must be > 0, got {self.max_relative_target}")
        if self.drop_frames_every < 0 or self.drop_frames_for < 1:
            raise ValueError("drop_frames_every must be >= 0 and drop_frames_for >= 1")
