"""The gymnasium and LeRobot adapters, driven by the engine end to end."""

import functools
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


@functools.cache  # registered in LeRobot's registry once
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


def _arm(tmp_path, frames):
    """A TestArm whose camera hands out `frames` in turn (None: no frame; "timeout": the
    read raises TimeoutError as LeRobot's cameras do; "same": the previous array again)."""
    TestArm, TestArmConfig = _make_lerobot_robot()
    arm = TestArm(TestArmConfig(id="t", calibration_dir=tmp_path))
    seq = iter(frames)
    last = {"img": None}

    def get_observation():
        f = next(seq)
        if f == "timeout":
            raise TimeoutError("camera: no new frame")
        obs = dict(arm.q)
        if f == "same":
            obs["top"] = last["img"]
        elif f is not None:
            last["img"] = np.full((4, 4, 3), f, np.uint8)
            obs["top"] = last["img"]
        return obs

    arm.get_observation = get_observation
    return arm


def test_lerobot_missing_frames_are_reused_then_reported_out(tmp_path):
    arm = _arm(tmp_path, [1, None, "same", "timeout", 2, None])
    robot = LeRobotRobot(arm, max_frame_reuse=2)
    robot.reset()
    images = []
    for _ in range(6):
        obs = robot.get_observation()
        images.append(int(obs["observation.images.top"][0, 0, 0, 0]))
        images.append(robot.cameras_ok)
    # frame 1 reused twice (missing, stale), then out (timeout: state kept); 2 fresh; reused
    assert images == [1, True, 1, True, 1, True, 1, False, 2, True, 2, True]
    assert robot.reused_frames == 3 and robot.frames_out == 1


def test_lerobot_missing_frame_without_reuse_raises_clearly(tmp_path):
    robot = LeRobotRobot(_arm(tmp_path, [None]))
    robot.reset()
    with pytest.raises(KeyError, match="no frame for camera 'top'"):
        robot.get_observation()


def test_lerobot_rename_map_and_delta_dims_sent_as_targets(tmp_path):
    TestArm, TestArmConfig = _make_lerobot_robot()
    arm = TestArm(TestArmConfig(id="t", calibration_dir=tmp_path))
    arm.q = {"shoulder.pos": 1.0, "elbow.pos": 2.0}
    space = ActionSpace(kinds=("delta", "absolute"), state_dim=2, state_source=(0, 1))
    robot = LeRobotRobot(
        arm,
        action_space=space,
        rename_map={"observation.images.top": "observation.images.cam0"},
    )
    robot.reset()
    obs = robot.get_observation()
    assert "observation.images.cam0" in obs and "observation.images.top" not in obs
    robot.send_action(np.array([[0.5, -3.0]]))
    assert arm.sent[-1] == {"shoulder.pos": 1.5, "elbow.pos": -3.0}
    undriven = ActionSpace(kinds=("delta", "absolute"), state_dim=2, state_source=(None, 1))
    with pytest.raises(ValueError, match="drive no state dim"):
        LeRobotRobot(arm, action_space=undriven)


class _GoalEnv(gym.Env):
    """A gymnasium-robotics-like goal env: state under "observation", a camera, nested dicts."""

    action_space = gym.spaces.Box(-1, 1, (2,))

    def reset(self, seed=None, options=None):
        return self._obs(), {"is_success": False}

    def _obs(self):
        return {
            "observation": np.zeros(2),
            "desired_goal": np.ones(2),
            "achieved_goal": np.zeros(2),
            "observation.velocity": np.zeros(2),
            "pixels": {"top": np.zeros((4, 4, 3), np.uint8)},
        }

    def step(self, action):
        return self._obs(), 0.0, False, False, {"is_success": True}


def test_gym_key_mapping_explicit_and_never_prefixed_twice():
    robot = GymRobot(
        _GoalEnv(), ActionSpace.delta(2), state_key="observation", env_state_key="desired_goal"
    )
    robot.reset()
    obs = robot.get_observation()
    assert sorted(obs) == [
        "observation.achieved_goal",
        features.ENV_STATE,
        "observation.images.top",
        features.STATE,
        "observation.velocity",
    ]
    np.testing.assert_array_equal(obs[features.ENV_STATE], [[1.0, 1.0]])
    robot.send_action(np.zeros((1, 2)))
    assert robot.success().tolist() == [True]


def test_gym_missing_default_state_key_lists_the_env_keys():
    robot = GymRobot(_GoalEnv(), ActionSpace.delta(2))
    robot.reset()
    with pytest.raises(KeyError, match="desired_goal.*state_key"):
        robot.get_observation()


def test_gym_vector_env_is_a_batch():
    envs = gym.vector.SyncVectorEnv([PointEnv for _ in range(3)])
    robot = GymRobot(envs, ActionSpace.delta(2))
    assert robot.num_envs == 3
    tl = Engine(
        robot,
        SimulatedDelayWorker(TrackingPolicy(action_kind="delta", speed=0.1), 1),
        EngineConfig(mode="vlash", execution_horizon=4),
        SimClock(),
    ).run(100)
    assert len(tl.ticks) == 15 and robot.done().all()
    assert tl.state_array().shape[1:] == (3, 2)
    np.testing.assert_allclose(tl.states[-1], [[1.0, -1.0]] * 3, atol=0.11)


def test_a_robots_max_relative_target_becomes_the_roll_forwards_rate_limit():
    from types import SimpleNamespace

    from vlash.runtime.adapters import LeRobotRobot

    keys = ["shoulder_pan.pos", "gripper.pos"]
    space = ActionSpace(("absolute", "delta"), 2, (0, 1))
    one = LeRobotRobot.rate_limited(space, SimpleNamespace(max_relative_target=5.0), keys)
    assert one.max_step == (5.0, float("inf"))  # a delta dim has no goal to clamp
    per = LeRobotRobot.rate_limited(
        ActionSpace.absolute(2), SimpleNamespace(max_relative_target={"gripper": 2.0}), keys
    )
    assert per.max_step == (float("inf"), 2.0)  # LeRobot names the motor, without ".pos"
    none = SimpleNamespace(max_relative_target=None)
    assert LeRobotRobot.rate_limited(space, none, keys) is space
    own = ActionSpace.absolute(2, max_step=1.0)  # the checkpoint's own limit wins
    assert LeRobotRobot.rate_limited(own, SimpleNamespace(max_relative_target=5.0), keys) is own


def test_vlash_sim_declares_its_arms_speed_limit_and_clamps_below_it():
    from vlash.sim.config_lerobot_robot import VlashSimRobotConfig
    from vlash.sim.lerobot_robot import VlashSimRobot

    cfg = VlashSimRobotConfig(fps=20.0)
    assert cfg.max_relative_target == pytest.approx(3.0 / 20.0)  # max_joint_velocity / fps
    robot = VlashSimRobot(VlashSimRobotConfig(max_relative_target=0.01))
    robot.connect()
    q0 = robot.get_observation()["shoulder.pos"]
    sent = robot.send_action({"shoulder.pos": q0 + 1.0, "elbow.pos": 0.0})
    assert sent["shoulder.pos"] == pytest.approx(q0 + 0.01)
    assert robot.get_observation()["shoulder.pos"] == pytest.approx(q0 + 0.01)
    robot.disconnect()
    with pytest.raises(ValueError, match="max_relative_target"):
        VlashSimRobotConfig(max_relative_target=0.0)
