"""A simulated LeRobot robot: a real `lerobot.robots.Robot` built on the project's own tasks.

``--robot.type=vlash_sim`` gives `vlash run` (and any LeRobot tool that takes a
`RobotConfig`) a robot with no hardware: the two-joint arm of one `vlash.sim.tasks` task,
commanded with absolute joint targets (``shoulder.pos``, ``elbow.pos``, as LeRobot arms
are), observed through its joint positions and a rendered camera in which the arm and the
task's objects are drawn. Each `send_action` advances the world one control period, so a
run in which nothing is sent (a dry run) leaves the arm where it is.

The rendered view is also a LeRobot `Camera` (``robot.cameras``), as LeRobot's recorder
expects of a robot with images. ``action_log`` writes every executed action to a file, for
tools that run the robot in a process of their own (``lerobot-replay``).

Fault knobs (for tests of the deploy path): ``drop_frames_every`` / ``drop_frames_for``
make some observations miss their camera frame, as a USB camera that times out does.
"""

from __future__ import annotations

import dataclasses
import json
from typing import IO, Any, ClassVar

import numpy as np
from lerobot.cameras.camera import Camera
from lerobot.cameras.configs import CameraConfig
from lerobot.robots.robot import Robot
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError

from vlash.sim import tasks as _tasks
from vlash.sim.config_lerobot_robot import MOTORS, VlashSimRobotConfig

EPISODE_STEPS = 10**9
"""A robot has no episodes: the task's world runs until the robot is disconnected."""


@dataclasses.dataclass(kw_only=True)
class SimCameraConfig(CameraConfig):
    """The rendered view's size and rate (not in LeRobot's camera registry: it needs a task)."""


class SimCamera(Camera):
    """The task's rendered view as a LeRobot camera: each read renders the world now."""

    def __init__(self, robot: VlashSimRobot):
        cfg = robot.config
        size = cfg.image_size
        super().__init__(SimCameraConfig(fps=round(cfg.fps), width=size, height=size))
        self._robot = robot

    @property
    def is_connected(self) -> bool:
        return self._robot.is_connected

    @staticmethod
    def find_cameras() -> list[dict[str, Any]]:
        return []  # nothing to discover: the camera exists only inside a VlashSimRobot

    def connect(self, warmup: bool = True) -> None:
        pass  # connected with its robot

    def read(self) -> np.ndarray:
        return self._robot._connected_task().render()[0]

    def async_read(self, timeout_ms: float = 200) -> np.ndarray:
        return self.read()  # rendering is synchronous: a frame is always new

    def read_latest(self, max_age_ms: int = 500) -> np.ndarray:
        return self.read()

    def disconnect(self) -> None:
        pass


class VlashSimRobot(Robot):
    """The arm of a `vlash.sim.tasks` task as a LeRobot robot (one environment)."""

    config_class = VlashSimRobotConfig
    name = "vlash_sim"
    last: ClassVar[VlashSimRobot | None] = None
    """The most recently created instance (to inspect a run started from the command line)."""

    def __init__(self, config: VlashSimRobotConfig):
        super().__init__(config)
        VlashSimRobot.last = self
        self.config: VlashSimRobotConfig = config
        _tasks.task_classes(config.task)  # an unknown task: a clear error now, not at connect
        self._task: _tasks.ArmTask | None = None
        self.reads = 0
        """Observations read since connect."""
        self.dropped_frames = 0
        self.sent: list[dict[str, float]] = []
        """Every action received since connect (for tests and dry-run checks)."""
        self.connects = 0
        self.disconnects = 0
        self.last_joints: dict[str, float] = {}
        """The joint positions of the last observation read."""
        self.initial_joints: dict[str, float] = {}
        """The joint positions of the first observation read after connecting."""
        self.cameras: dict[str, Camera] = {config.camera: SimCamera(self)}
        self._action_log: IO[str] | None = None

    # ---- features -----------------------------------------------------------------------
    @property
    def _motors(self) -> list[str]:
        return list(MOTORS)

    @property
    def observation_features(self) -> dict:
        size = self.config.image_size
        return {**dict.fromkeys(self._motors, float), self.config.camera: (size, size, 3)}

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(self._motors, float)

    # ---- connection ---------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self._task is not None

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self} already connected")
        cfg = self.config
        task_cls, _ = _tasks.task_classes(cfg.task)
        task_cfg = dataclasses.replace(
            task_cls.config_cls(),
            dt=1.0 / cfg.fps,
            episode_steps=EPISODE_STEPS,
            render=True,
            image_size=cfg.image_size,
        )
        self._task = _tasks.make_task(
            cfg.task, 1, "absolute", cfg.seed, disturbance=cfg.disturbance, config=task_cfg
        )
        self.reads = self.dropped_frames = 0
        self.sent = []
        self.initial_joints = {}
        self.connects += 1
        if cfg.action_log is not None:
            self._action_log = open(cfg.action_log, "a", encoding="utf-8")  # noqa: SIM115

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def disconnect(self) -> None:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        self._task = None
        self.disconnects += 1
        if self._action_log is not None:
            self._action_log.close()
            self._action_log = None

    # ---- I/O ----------------------------------------------------------------------------
    def _connected_task(self) -> _tasks.ArmTask:
        if self._task is None:
            raise DeviceNotConnectedError(f"{self} is not connected")
        return self._task

    def _frame_dropped(self) -> bool:
        every, length = self.config.drop_frames_every, self.config.drop_frames_for
        return every > 0 and self.reads >= every and (self.reads - every) % every < length

    def get_observation(self) -> dict[str, Any]:
        task = self._connected_task()
        self.reads += 1
        obs: dict[str, Any] = {m: float(q) for m, q in zip(self._motors, task.q[0], strict=True)}
        self.last_joints = dict(obs)
        if not self.initial_joints:
            self.initial_joints = dict(obs)
        if self._frame_dropped():
            self.dropped_frames += 1
        else:
            obs[self.config.camera] = self.cameras[self.config.camera].read()
        return obs

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        task = self._connected_task()
        missing = [m for m in self._motors if m not in action]
        if missing:
            raise ValueError(f"action is missing {missing}; expected {self._motors}")
        target = np.array([[float(action[m]) for m in self._motors]])
        limit = self.config.max_relative_target
        own = task.config.arm.max_joint_velocity * task.config.dt
        if limit is not None and limit < own * (1 - 1e-9):  # LeRobot's clamp: near the present
            target = np.clip(target, task.q - limit, task.q + limit)  # (the arm's own: no-op)
        task.send_action(target)
        sent = {m: float(v) for m, v in zip(self._motors, target[0], strict=True)}
        self.sent.append(sent)
        if self._action_log is not None:
            self._action_log.write(json.dumps(sent) + "\n")
            self._action_log.flush()  # a tool that is killed still leaves what it executed
        return sent

    @property
    def instruction(self) -> str:
        """The task's instruction (e.g. for ``--task`` when a policy needs one)."""
        task_cls, _ = _tasks.task_classes(self.config.task)
        return task_cls.instruction
