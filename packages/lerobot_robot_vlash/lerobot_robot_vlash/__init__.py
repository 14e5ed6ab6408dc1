"""vlash's LeRobot devices, registered on import (LeRobot's plugin discovery imports this).

- ``--robot.type=vlash_sim``: `vlash.sim.lerobot_robot.VlashSimRobot`, a simulated arm.
- ``--teleop.type=vlash_scripted``: `vlash.sim.lerobot_teleop.VlashScriptedTeleop`, a
  headless scripted leader arm for it.
"""

from vlash.sim.config_lerobot_robot import VlashSimRobotConfig
from vlash.sim.config_lerobot_teleop import VlashScriptedTeleopConfig
from vlash.sim.lerobot_robot import VlashSimRobot
from vlash.sim.lerobot_teleop import VlashScriptedTeleop

__all__ = [
    "VlashScriptedTeleop",
    "VlashScriptedTeleopConfig",
    "VlashSimRobot",
    "VlashSimRobotConfig",
]
