"""The gymnasium and LeRobot adapters, driven by the engine end to end."""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest

from vlash.core import features
from vlash.core.action_space import ActionSpace
from vlash.runtime.adapters import GymRobot, LeRobotRobot
from vlash.runtime.clock import SimClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.workers import SimulatedDelayWorker
from vlash.sim.reacher import TrackingPolicy


class PointEnv(gym.Env):
    """2-D point that moves by the (delta) action; episode ends after 15 steps."""

    observation_space = gym.spaces.Dict(
        {
            "agent_pos": gym.spaces.Box(-10, 10, (2,)),
            "environment_state": gym.spaces.Box(-10, 10, (2,)),
        }
    )
    action_space = gym.spaces.Box(-1, 1, (2,))

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.t = np.zeros(2), 0
        return self._obs(), {}

    def _obs(self):
        return {"agent_pos": self.pos.copy(), "environment_state": np.array([1.0, -1.0])}

    def step(self, action):
        self.pos = self.pos + action
        self.t += 1
        return self._obs(), -float(np.linalg.norm(self.pos - [1, -1])), False, self.t >= 15, {}


def test_gym_env_through_engine_until_truncated():
    robot = GymRobot(PointEnv(), ActionSpace.delta(2), task="reach")
    policy = TrackingPolicy(action_kind="delta", speed=0.1)
    tl = Engine(
        robot,
        SimulatedDelayWorker(policy, 1),
        EngineConfig(mode="vlash", execution_horizon=4),
        SimClock(),
    ).run(100)
    assert len(tl.ticks) == 15  # stopped when the episode ended
    assert robot.done().all()
    np.testing.assert_allclose(robot.env.pos, [1.0, -1.0], atol=0.11)
    obs = robot.get_observation()
    assert obs[features.STATE].shape == (1, 2) and obs[features.TASK] == ["reach"]


def test_gym_missing_state_key_is_clear():
    robot = GymRobot(PointEnv(), ActionSpace.delta(2), state_key="qpos")
    robot.reset()
    with pytest.raises(KeyError, match="no 'qpos'"):
        robot.get_observation()


def _make_lerobot_robot():
    from lerobot.robots import Robot, RobotConfig

    @RobotConfig.register_subclass("vlash_test_arm")
    @dataclass(kw_only=True)
    class TestArmConfig(RobotConfig):
        pass

    class TestArm(Robot):
        """A real lerobot.robots.Robot subclass with two motors and a camera, in memory."""

        config_class = TestArmConfig
        name = "vlash_test_arm"

        def __init__(self, config):
            super().__init__(config)
            self._connected = False
            self.q = {"shoulder.pos": 0.0, "elbow.pos": 0.0}
            self.sent = []

        observation_features = property(
            lambda self: {"shoulder.pos": float, "elbow.pos": float, "top": (4, 4, 3)}
        )
        action_features = property(lambda self: {"shoulder.pos": float, "elbow.pos": float})
        is_connected = property(lambda self: self._connected)
        is_calibrated = property(lambda self: True)

        def connect(self, calibrate=True):
            self._connected = True

        def calibrate(self):
            pass

        def configure(self):
            pass

        def get_observation(self):
            return {**self.q, "top": np.zeros((4, 4, 3), np.uint8)}

        def send_action(self, action):
            self.sent.append(dict(action))
            self.q.update(action)
            return action

        def disconnect(self):
            self._connected = False

    return TestArm, TestArmConfig


def test_lerobot_robot_through_engine(tmp_path):
    TestArm, TestArmConfig = _make_lerobot_robot()
    arm = TestArm(TestArmConfig(id="t", calibration_dir=tmp_path))
    robot = LeRobotRobot(arm, task="wave")
    assert robot.state_keys == ["shoulder.pos", "elbow.pos"] and robot.camera_keys == ["top"]
    assert robot.action_space.is_absolute

    class FixedTarget(TrackingPolicy):
        def infer(self, observation, rtc=None):
            obs = dict(observation)
            obs[features.ENV_STATE] = np.array([[0.3, -0.3]])
            assert observation["observation.images.top"].shape == (1, 4, 4, 3)
            return super().infer(obs, rtc)

    tl = Engine(
        robot,
        SimulatedDelayWorker(FixedTarget(speed=0.05), 0),
        EngineConfig(mode="sync"),
        SimClock(),
    ).run(12)
    assert arm.is_connected and len(arm.sent) == len(tl.ticks) == 12
    assert set(arm.sent[-1]) == {"shoulder.pos", "elbow.pos"}
    assert arm.q["shoulder.pos"] == pytest.approx(0.3) and arm.q["elbow.pos"] == pytest.approx(-0.3)
