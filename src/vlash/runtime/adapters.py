"""Thin adapters that put a gymnasium environment or a LeRobot robot behind `Robot`.

Both are a batch of one. Neither imports its library: they duck-type the objects handed to
them, so the runtime imports without gymnasium or LeRobot.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from vlash.core import features
from vlash.core.action_space import ActionSpace


def _default_gym_obs(obs: Any, state_key: str) -> dict[str, np.ndarray]:
    if not isinstance(obs, Mapping):
        return {features.STATE: np.asarray(obs, dtype=np.float64)}
    if state_key not in obs:
        raise KeyError(f"gym observation has no {state_key!r}; keys: {sorted(obs)}")
    out = {features.STATE: np.asarray(obs[state_key], dtype=np.float64)}
    for k, v in obs.items():
        if k == state_key:
            continue
        v = np.asarray(v)
        if v.ndim == 3 and v.dtype == np.uint8:
            out[features.IMAGES_PREFIX + k] = v
        else:
            out[f"observation.{k}"] = v
    return out


class GymRobot:
    """A gymnasium.Env as a batch-of-one robot. After the episode ends (terminated or
    truncated) actions are no longer sent to the env and `done()` is True."""

    def __init__(
        self,
        env: Any,
        action_space: ActionSpace,
        *,
        state_key: str = "agent_pos",
        obs_fn: Callable[[Any], dict[str, np.ndarray]] | None = None,
        task: str | None = None,
    ):
        self.env = env
        self._space = action_space
        self._obs_fn = obs_fn or (lambda o: _default_gym_obs(o, state_key))
        self.task = task
        self._obs: Any = None
        self._done = False
        self.total_reward = 0.0
        self.last_info: dict = {}

    @property
    def num_envs(self) -> int:
        return 1

    @property
    def action_space(self) -> ActionSpace:
        return self._space

    def reset(self, seed: int | None = None) -> None:
        self._obs, self.last_info = self.env.reset(seed=seed)
        self._done = False
        self.total_reward = 0.0

    def get_observation(self) -> dict[str, Any]:
        if self._obs is None:
            raise RuntimeError("GymRobot.get_observation() before reset()")
        out: dict[str, Any] = {k: np.asarray(v)[None] for k, v in self._obs_fn(self._obs).items()}
        if self.task is not None:
            out[features.TASK] = [self.task]
        return out

    def send_action(self, action: np.ndarray) -> None:
        if self._done:
            return
        a = np.asarray(action)[0].astype(np.float32)
        self._obs, reward, terminated, truncated, self.last_info = self.env.step(a)
        self.total_reward += float(reward)
        self._done = bool(terminated or truncated)

    def done(self) -> np.ndarray:
        return np.array([self._done])


class LeRobotRobot:
    """A connected LeRobot `Robot` (lerobot.robots.Robot) as a batch-of-one robot.

    State: the float-valued observation features, in order (e.g. "shoulder_pan.pos", ...).
    Cameras: the (H, W, C)-shaped observation features, under observation.images.<name>.
    Actions: the action features in order; absolute joint targets by default, and each
    action feature drives the observation feature of the same name.
    """

    def __init__(
        self, robot: Any, *, task: str | None = None, action_space: ActionSpace | None = None
    ):
        self.robot = robot
        obs_ft = dict(robot.observation_features)
        self.state_keys = [k for k, v in obs_ft.items() if v is float]
        self.camera_keys = [k for k, v in obs_ft.items() if isinstance(v, tuple) and len(v) == 3]
        self.action_keys = list(robot.action_features)
        if not self.state_keys:
            raise ValueError(
                "the LeRobot robot exposes no float observation features (robot state)"
            )
        if action_space is None:
            src = tuple(
                self.action_keys.index(k) if k in self.action_keys else None
                for k in self.state_keys
            )
            action_space = ActionSpace(
                kinds=tuple("absolute" for _ in self.action_keys),
                state_dim=len(self.state_keys),
                state_source=src,
            )
        if action_space.action_dim != len(self.action_keys):
            raise ValueError(
                f"action space has {action_space.action_dim} dims, robot has {len(self.action_keys)} action features"
            )
        self._space = action_space
        self.task = task

    @property
    def num_envs(self) -> int:
        return 1

    @property
    def action_space(self) -> ActionSpace:
        return self._space

    def reset(self, seed: int | None = None) -> None:
        if not self.robot.is_connected:
            self.robot.connect()

    def get_observation(self) -> dict[str, Any]:
        raw = self.robot.get_observation()
        missing = [k for k in self.state_keys + self.camera_keys if k not in raw]
        if missing:
            raise KeyError(f"robot observation is missing {missing}")
        out: dict[str, Any] = {
            features.STATE: np.array([[float(raw[k]) for k in self.state_keys]]),
        }
        for k in self.camera_keys:
            out[features.IMAGES_PREFIX + k] = np.asarray(raw[k])[None]
        if self.task is not None:
            out[features.TASK] = [self.task]
        return out

    def send_action(self, action: np.ndarray) -> None:
        a = np.asarray(action, dtype=np.float64)[0]
        self.robot.send_action({k: float(v) for k, v in zip(self.action_keys, a, strict=True)})
