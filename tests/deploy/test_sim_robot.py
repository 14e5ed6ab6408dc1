"""vlash_sim: a real lerobot.robots.Robot in LeRobot's registry, built on vlash.sim.tasks."""

from __future__ import annotations

import numpy as np
import pytest
from lerobot.robots import Robot, RobotConfig, make_robot_from_config
from lerobot.utils.errors import DeviceNotConnectedError

from vlash.sim.config_lerobot_robot import VlashSimRobotConfig
from vlash.sim.lerobot_robot import VlashSimRobot


def test_registered_and_found_by_lerobots_factory(tmp_path):
    assert RobotConfig.get_choice_class("vlash_sim") is VlashSimRobotConfig
    robot = make_robot_from_config(VlashSimRobotConfig(calibration_dir=tmp_path))
    assert isinstance(robot, VlashSimRobot) and isinstance(robot, Robot)
    assert robot.observation_features == {
        "shoulder.pos": float,
        "elbow.pos": float,
        "top": (96, 96, 3),
    }
    assert robot.action_features == {"shoulder.pos": float, "elbow.pos": float}


def test_absolute_joint_targets_move_the_arm_and_the_camera_sees_it(tmp_path):
    robot = VlashSimRobot(
        VlashSimRobotConfig(calibration_dir=tmp_path, image_size=64, disturbance=0)
    )
    with pytest.raises(DeviceNotConnectedError):
        robot.get_observation()
    robot.connect()
    first = robot.get_observation()
    assert first["top"].shape == (64, 64, 3) and first["top"].dtype == np.uint8
    target = {"shoulder.pos": first["shoulder.pos"] + 0.3, "elbow.pos": first["elbow.pos"] - 0.3}
    for _ in range(40):
        robot.send_action(target)
    moved = robot.get_observation()
    assert moved["shoulder.pos"] == pytest.approx(target["shoulder.pos"], abs=1e-6)
    assert moved["elbow.pos"] == pytest.approx(target["elbow.pos"], abs=1e-6)
    changed = np.abs(moved["top"].astype(int) - first["top"].astype(int)).sum(-1) > 30
    assert changed.sum() > 20  # the arm is drawn, and drawn where it is
    robot.disconnect()
    assert not robot.is_connected


def test_frame_drop_knob(tmp_path):
    cfg = VlashSimRobotConfig(calibration_dir=tmp_path, drop_frames_every=3, drop_frames_for=2)
    robot = VlashSimRobot(cfg)
    robot.connect()
    has = ["top" in robot.get_observation() for _ in range(9)]
    assert has == [True, True, False, False, True, False, False, True, False]
    assert robot.dropped_frames == 5


def test_bad_settings_are_clear(tmp_path):
    with pytest.raises(ValueError, match="image_size"):
        VlashSimRobotConfig(image_size=4)
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        VlashSimRobot(VlashSimRobotConfig(task="nope", calibration_dir=tmp_path))
