"""Pre-flight: what the robot provides against what the policy reads, checked before the
first action, with one error that lists every mismatch (instead of a deep error at the
first inference, or a policy silently fed the wrong camera)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vlash.core import features as _features

VLA_TYPES = frozenset({"small_vla", "pi0", "pi05", "pi0_fast", "smolvla", "xvla", "groot"})
"""Policy types conditioned on a language instruction (they need ``--task``)."""


class FeatureMismatchError(ValueError):
    """The robot and the policy do not fit; `mismatches` lists every reason."""

    def __init__(self, mismatches: list[str]):
        self.mismatches = list(mismatches)
        lines = "\n".join(f"  - {m}" for m in self.mismatches)
        super().__init__(
            f"the robot does not provide what the policy reads ({len(self.mismatches)} "
            f"mismatch{'es' if len(self.mismatches) != 1 else ''}):\n{lines}"
        )


@dataclass(frozen=True)
class PolicyFeatures:
    """What a policy reads and writes, as far as its checkpoint says."""

    policy_type: str
    state_dim: int
    action_dim: int
    cameras: Mapping[str, tuple[int, ...] | None] | None
    """Camera key (observation.images.*) -> (C, H, W) (None: any size); None: the policy
    does not name its cameras (it reads `num_cameras` of them in sorted key order)."""
    num_cameras: int
    needs_task: bool
    env_state_dim: int = 0
    state_names: tuple[str, ...] | None = None
    action_names: tuple[str, ...] | None = None


@dataclass(frozen=True)
class RobotFeatures:
    """What a LeRobot robot provides, with camera keys as the policy will see them."""

    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    cameras: Mapping[str, tuple[int, ...]]
    """observation.images.<name> (after the rename map) -> (H, W, C)."""
    raw_keys: tuple[str, ...]
    """Observation keys before renaming (observation.state, observation.images.<name>)."""

    @classmethod
    def of(cls, robot: Any, rename_map: Mapping[str, str]) -> RobotFeatures:
        """From a `lerobot.robots.Robot` (its features are readable before connecting)."""
        obs = dict(robot.observation_features)
        state = tuple(k for k, v in obs.items() if v is float)
        cams = {
            _features.IMAGES_PREFIX + k: tuple(v)
            for k, v in obs.items()
            if isinstance(v, tuple) and len(v) == 3
        }
        return cls(
            state_names=state,
            action_names=tuple(robot.action_features),
            cameras={rename_map.get(k, k): v for k, v in cams.items()},
            raw_keys=(_features.STATE, *cams),
        )


def read_config(directory: Path) -> dict[str, Any]:
    file = directory / "config.json"
    try:
        return dict(json.loads(file.read_text()))
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{file}: cannot read the policy config ({e})") from None


def _shape(ft: Any) -> tuple[int, ...]:
    return tuple(int(x) for x in (ft.get("shape") or ()))


def policy_features(config: Mapping[str, Any]) -> PolicyFeatures:
    """From a checkpoint's config.json (vlash's small_vla / flow_mixer, or LeRobot's)."""
    ptype = str(config.get("type", ""))
    if ptype == "small_vla":
        return PolicyFeatures(
            ptype,
            state_dim=int(config.get("state_dim", 2)),
            action_dim=int(config.get("action_dim", 2)),
            cameras=None,
            num_cameras=int(config.get("num_cameras", 1)),
            needs_task=True,
        )
    if ptype == "flow_mixer":
        return PolicyFeatures(
            ptype,
            state_dim=int(config["state_dim"]),
            action_dim=int(config["action_dim"]),
            cameras={},
            num_cameras=0,
            needs_task=False,
            env_state_dim=int(config.get("env_dim", 0)),
        )
    inputs = dict(config.get("input_features") or {})
    outputs = dict(config.get("output_features") or {})
    cams = {k: _shape(v) or None for k, v in inputs.items() if v.get("type") == "VISUAL"}
    state = next((_shape(v) for v in inputs.values() if v.get("type") == "STATE"), (0,))
    env = next((_shape(v) for v in inputs.values() if v.get("type") == "ENV"), (0,))
    action = next((_shape(v) for v in outputs.values() if v.get("type") == "ACTION"), (0,))
    names = config.get("action_feature_names")
    return PolicyFeatures(
        ptype,
        state_dim=int(state[-1]) if state else 0,
        action_dim=int(action[-1]) if action else 0,
        cameras=cams,
        num_cameras=len(cams),
        needs_task=ptype in VLA_TYPES,
        env_state_dim=int(env[-1]) if env else 0,
        action_names=tuple(names) if names else None,
    )


def mismatches(
    robot: RobotFeatures,
    policy: PolicyFeatures,
    *,
    task: str,
    rename_map: Mapping[str, str],
) -> list[str]:
    """Every way the robot (after `rename_map`) does not give the policy what it reads."""
    out: list[str] = []
    unknown = sorted(set(rename_map) - set(robot.raw_keys))
    if unknown:
        out.append(
            f"--rename_map renames {unknown}, which the robot does not provide; its "
            f"observation keys: {list(robot.raw_keys)}"
        )
    ns, na = len(robot.state_names), len(robot.action_names)
    if ns != policy.state_dim:
        out.append(
            f"state: the policy reads {policy.state_dim} dims, the robot provides {ns} "
            f"{list(robot.state_names)}"
        )
    elif policy.state_names is not None and tuple(policy.state_names) != robot.state_names:
        out.append(
            f"state names: the policy was trained on {list(policy.state_names)}, the robot "
            f"provides {list(robot.state_names)}"
        )
    if na != policy.action_dim:
        out.append(
            f"action: the policy writes {policy.action_dim} dims, the robot takes {na} "
            f"{list(robot.action_names)}"
        )
    elif policy.action_names is not None and tuple(policy.action_names) != robot.action_names:
        out.append(
            f"action names: the policy was trained on {list(policy.action_names)}, the robot "
            f"takes {list(robot.action_names)}"
        )
    if policy.env_state_dim:
        out.append(
            f"{_features.ENV_STATE}: the policy reads {policy.env_state_dim} dims of "
            "environment state, which a LeRobot robot does not provide"
        )
    if policy.cameras is None:
        if len(robot.cameras) != policy.num_cameras:
            out.append(
                f"cameras: the policy reads {policy.num_cameras}, the robot provides "
                f"{len(robot.cameras)} {sorted(robot.cameras)}"
            )
    else:
        for key, shape in policy.cameras.items():
            if key not in robot.cameras:
                out.append(
                    f"camera {key!r}: the policy reads it, the robot provides "
                    f"{sorted(robot.cameras) or 'no camera'} (map one with "
                    f'--rename_map=\'{{"<robot key>": "{key}"}}\')'
                )
                continue
            h, w, c = robot.cameras[key]
            if shape is not None and tuple(shape) != (c, h, w):
                out.append(
                    f"camera {key!r}: the policy reads (C, H, W) = {tuple(shape)}, the robot "
                    f"gives {(c, h, w)}"
                )
        # cameras the policy does not read are left out of its observation, not an error
    for key, (_h, _w, c) in robot.cameras.items():
        if c != 3:
            out.append(f"camera {key!r}: {c} channels, the policy reads RGB (3)")
    if policy.needs_task and not task.strip():
        out.append(
            f"task: a {policy.policy_type} policy is conditioned on an instruction; pass "
            '--task="..."'
        )
    return out


def check(
    robot: RobotFeatures,
    policy: PolicyFeatures,
    *,
    task: str,
    rename_map: Mapping[str, str],
) -> None:
    """Raise FeatureMismatchError listing every mismatch (nothing when they fit)."""
    found = mismatches(robot, policy, task=task, rename_map=rename_map)
    if found:
        raise FeatureMismatchError(found)
