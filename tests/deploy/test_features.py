"""The pre-flight check against LeRobot-style policy configs (named cameras with shapes,
state and action names) and the --policy.path resolution without loading weights."""

from __future__ import annotations

import json

import pytest

from vlash.deploy.features import PolicyFeatures, RobotFeatures, check, mismatches, policy_features
from vlash.deploy.loading import resolve_source

ROBOT = RobotFeatures(
    state_names=("shoulder.pos", "elbow.pos"),
    action_names=("shoulder.pos", "elbow.pos"),
    cameras={"observation.images.top": (32, 32, 3)},
    raw_keys=("observation.state", "observation.images.top"),
)
SMOLVLA_CONFIG = {
    "type": "smolvla",
    "input_features": {
        "observation.state": {"type": "STATE", "shape": [2]},
        "observation.images.camera1": {"type": "VISUAL", "shape": [3, 32, 32]},
    },
    "output_features": {"action": {"type": "ACTION", "shape": [2]}},
}


def test_lerobot_policy_features_from_config_json():
    ft = policy_features(SMOLVLA_CONFIG)
    assert ft.state_dim == 2 and ft.action_dim == 2 and ft.needs_task
    assert ft.cameras == {"observation.images.camera1": (3, 32, 32)}


def test_camera_names_and_shapes_after_the_rename_map():
    ft = policy_features(SMOLVLA_CONFIG)
    found = mismatches(ROBOT, ft, task="pick", rename_map={})
    assert len(found) == 1 and "camera 'observation.images.camera1'" in found[0]
    assert "--rename_map" in found[0]
    renamed = RobotFeatures(
        ROBOT.state_names,
        ROBOT.action_names,
        {"observation.images.camera1": (32, 32, 3)},
        ROBOT.raw_keys,
    )
    rename = {"observation.images.top": "observation.images.camera1"}
    check(renamed, ft, task="pick", rename_map=rename)  # fits: no error
    small = RobotFeatures(
        ROBOT.state_names,
        ROBOT.action_names,
        {"observation.images.camera1": (24, 32, 3)},
        ROBOT.raw_keys,
    )
    (msg,) = mismatches(small, ft, task="pick", rename_map=rename)
    assert "(C, H, W) = (3, 32, 32), the robot gives (3, 24, 32)" in msg


def test_state_and_action_names_when_the_policy_records_them():
    ft = PolicyFeatures(
        "pi05",
        2,
        2,
        cameras={},
        num_cameras=0,
        needs_task=False,
        state_names=("a.pos", "b.pos"),
        action_names=("a.pos", "b.pos"),
    )
    found = mismatches(ROBOT, ft, task="", rename_map={})
    assert [m.split(":")[0] for m in found] == ["state names", "action names"]


def test_environment_state_policies_are_refused_clearly():
    ft = policy_features({"type": "flow_mixer", "state_dim": 2, "action_dim": 2, "env_dim": 6})
    (msg,) = mismatches(ROBOT, ft, task="", rename_map={})
    assert "environment state" in msg


def test_a_lerobot_dir_without_vlash_json_resolves_with_no_action_space(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps(SMOLVLA_CONFIG))
    src = resolve_source(str(tmp_path))
    assert not src.vlash_checkpoint and src.policy_type == "smolvla"
    assert src.action_space is None and src.trained_offsets is None
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="neither a vlash checkpoint"):
        resolve_source(str(tmp_path / "empty"))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        resolve_source(str(tmp_path / "missing"))
