"""A scripted LeRobot teleoperator for the simulated robot (``--teleop.type=vlash_scripted``).

LeRobot 0.6.1's teleoperators need a leader arm, a gamepad, a phone or a keyboard library;
this one needs nothing, so `lerobot-record` and `lerobot-teleoperate` run headless (in CI, on
a server). It emits absolute joint targets (``shoulder.pos``, ``elbow.pos``: the action
features of ``vlash_sim``) along minimum-jerk segments between seeded random waypoints around
the task's home pose. The script is a function of the tick count, not of the wall clock, so
two recordings with one seed hold the same actions.
"""

from __future__ import annotations

import bisect

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError

from vlash.sim import arm as _arm
from vlash.sim import tasks as _tasks
from vlash.sim.config_lerobot_robot import MOTORS
from vlash.sim.config_lerobot_teleop import VlashScriptedTeleopConfig

SPEED_MARGIN = 0.9
"""The fraction of the joint speed limit a scripted move may reach at its peak."""


def minimum_jerk(s: float) -> float:
    """The minimum-jerk profile on [0, 1]: zero velocity and acceleration at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


class VlashScriptedTeleop(Teleoperator):
    """Seeded joint waypoints, interpolated with a minimum-jerk profile, one tick per call."""

    config_class = VlashScriptedTeleopConfig
    name = "vlash_scripted"

    def __init__(self, config: VlashScriptedTeleopConfig):
        super().__init__(config)
        self.config: VlashScriptedTeleopConfig = config
        task_cls, _ = _tasks.task_classes(config.task)  # unknown task: a clear error now
        task_cfg = task_cls.config_cls()
        self._arm = task_cfg.arm
        self._home = _arm.inverse_kinematics(self._arm, np.asarray(task_cfg.home, dtype=float))
        self._connected = False
        self._restart()

    def _restart(self) -> None:
        """Back to tick 0 of the seed's script (the home pose first)."""
        self._tick = 0
        self._rng = np.random.default_rng(self.config.seed)
        self._waypoints: list[np.ndarray] = [self._home.copy()]
        self._starts: list[float] = [0.0]
        """Seconds at which the move away from waypoint k starts."""

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(MOTORS, float)

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        if self._connected:
            raise DeviceAlreadyConnectedError(f"{self} already connected")
        self._connected = True
        self._restart()

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def _extend(self, t: float) -> None:
        """Draw waypoints until the script reaches past `t` seconds."""
        while self._starts[-1] <= t:
            offset = self._rng.uniform(-1.0, 1.0, size=2) * self.config.amplitude
            q = np.clip(self._home + offset, self._arm.joint_low, self._arm.joint_high)
            # the segment lasts segment_s, or longer where the arm could not follow: a
            # minimum-jerk move peaks at 1.875x its mean speed
            step = float(np.abs(q - self._waypoints[-1]).max())
            peak = SPEED_MARGIN * self._arm.max_joint_velocity
            duration = max(self.config.segment_s, 1.875 * step / peak)
            self._waypoints.append(q)
            self._starts.append(self._starts[-1] + duration)

    def target(self, tick: int) -> np.ndarray:
        """The joint target [2] of tick `tick` (0: the home pose)."""
        t = tick / self.config.fps
        self._extend(t)
        k = bisect.bisect_right(self._starts, t) - 1  # the segment t falls in
        a, b = self._waypoints[k], self._waypoints[k + 1]
        frac = (t - self._starts[k]) / (self._starts[k + 1] - self._starts[k])
        return a + (b - a) * minimum_jerk(frac)

    def get_action(self) -> dict[str, float]:
        if not self._connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        q = self.target(self._tick)
        self._tick += 1
        return {m: float(v) for m, v in zip(MOTORS, q, strict=True)}

    def send_feedback(self, feedback: dict) -> None:
        pass  # a script has no motors to drive

    def disconnect(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        self._connected = False
