"""The config of the scripted teleoperator for the simulated robot, registered in LeRobot's
teleoperator registry as ``vlash_scripted`` (``--teleop.type=vlash_scripted``).

A config module of its own, as LeRobot's plugins have, so that LeRobot's
``make_teleoperator_from_config`` finds ``VlashScriptedTeleop`` in `vlash.sim.lerobot_teleop`
by its naming convention.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("vlash_scripted")
@dataclass(kw_only=True)
class VlashScriptedTeleopConfig(TeleoperatorConfig):
    """A leader arm that needs no hardware and no keyboard: it moves through seeded random
    joint waypoints around the task's home pose, one minimum-jerk segment per waypoint."""

    task: str = "reach_jump"
    """The `vlash.sim.tasks` task whose home pose and joint limits the waypoints respect."""
    fps: float = 20.0
    """Calls per second the script assumes (`lerobot-record`'s ``--dataset.fps``): the script
    advances one tick per `get_action`, so a recording is the same at any wall-clock speed."""
    segment_s: float = 1.0
    """Seconds from one waypoint to the next (longer where the joint speed limit needs it)."""
    amplitude: float = 0.6
    """rad: how far (per joint) a waypoint may be from the home pose."""
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.fps > 0 or not self.segment_s > 0:
            raise ValueError(f"fps and segment_s must be > 0, got {self.fps}, {self.segment_s}")
        if not 0 <= self.amplitude <= 3.0:
            raise ValueError(f"amplitude must be in [0, 3] rad, got {self.amplitude}")
