"""Thin adapters that put a gymnasium environment or a LeRobot robot behind `Robot`.

A LeRobot robot is a batch of one, a gymnasium env too, a gymnasium vector env a batch.
Neither adapter imports its library: they duck-type the objects handed to them, so the
runtime imports without gymnasium or LeRobot.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from vlash.core import features
from vlash.core.action_space import ActionSpace

STATE_KEYS = ("agent_pos", "observation.state", "state", "robot_state", "proprio", "qpos")
"""Keys `GymRobot` looks for, in order, when no `state_key` is given (LeRobot's gym envs use
agent_pos)."""


def _feature_name(key: str) -> str:
    """A gym observation key as a LeRobot feature name (never prefixed twice)."""
    if key.startswith("observation."):
        return key
    if key == "environment_state":
        return features.ENV_STATE
    return f"observation.{key}"


def _is_image(v: np.ndarray, batched: bool) -> bool:
    return v.dtype == np.uint8 and v.ndim == (4 if batched else 3)


class GymObsMap:
    """How a gymnasium observation becomes the policy's observation (LeRobot feature names).

    state_key: the key of the robot state (-> observation.state); None: the first of
        `STATE_KEYS` present. A non-dict observation is the state itself.
    env_state_key: key(s) concatenated into observation.environment_state (the world part the
        roll-forward keeps), e.g. a goal env's ``("desired_goal",)``.
    image_keys: env key -> camera name (-> observation.images.<name>); None: every uint8
        H x W x C array, and each entry of a "pixels" dict, under its own name.
    other keys: under observation.<key> (kept as is when already named observation.*).
    """

    def __init__(
        self,
        state_key: str | None = None,
        env_state_key: str | Sequence[str] | None = None,
        image_keys: Mapping[str, str] | None = None,
    ):
        self.state_key = state_key
        self.env_state_keys = (
            (env_state_key,) if isinstance(env_state_key, str) else tuple(env_state_key or ())
        )
        self.image_keys = None if image_keys is None else dict(image_keys)

    def _state_key(self, obs: Mapping[str, Any]) -> str:
        if self.state_key is not None:
            if self.state_key not in obs:
                raise KeyError(
                    f"gym observation has no {self.state_key!r}; keys: {sorted(obs)}. Pass "
                    "GymRobot(state_key=...) naming the robot state"
                )
            return self.state_key
        for k in STATE_KEYS:
            if k in obs:
                return k
        raise KeyError(
            f"gym observation has none of the state keys {list(STATE_KEYS)}; keys: "
            f"{sorted(obs)}. Pass GymRobot(state_key=...) naming the robot state (and "
            "env_state_key / image_keys for the rest)"
        )

    def __call__(self, obs: Any, batched: bool = False) -> dict[str, np.ndarray]:
        if not isinstance(obs, Mapping):
            return {features.STATE: np.asarray(obs, dtype=np.float64)}
        skey = self._state_key(obs)
        out = {features.STATE: np.asarray(obs[skey], dtype=np.float64)}
        missing = [k for k in self.env_state_keys if k not in obs]
        if missing:
            raise KeyError(f"gym observation has no {missing}; keys: {sorted(obs)}")
        if self.env_state_keys:
            lead = out[features.STATE].shape[:1] if batched else ()
            parts = [np.asarray(obs[k], dtype=np.float64) for k in self.env_state_keys]
            out[features.ENV_STATE] = np.concatenate([v.reshape(*lead, -1) for v in parts], axis=-1)
        if self.image_keys is not None:
            absent = [k for k in self.image_keys if k not in obs]
            if absent:
                raise KeyError(f"gym observation has no image key(s) {absent}; keys: {sorted(obs)}")
        for k, v in obs.items():
            if k == skey or k in self.env_state_keys:
                continue
            if self.image_keys is not None and k in self.image_keys:
                out[features.IMAGES_PREFIX + self.image_keys[k]] = np.asarray(v)
            elif k == "pixels" and isinstance(v, Mapping):
                if self.image_keys is None:
                    for cam, img in v.items():
                        out[features.IMAGES_PREFIX + cam] = np.asarray(img)
            elif isinstance(v, Mapping):
                continue  # nested non-image groups are not features
            elif self.image_keys is None and _is_image(np.asarray(v), batched):
                out[features.IMAGES_PREFIX + k] = np.asarray(v)
            elif not (self.image_keys is not None and _is_image(np.asarray(v), batched)):
                out[_feature_name(k)] = np.asarray(v)
        return out


class GymRobot:
    """A gymnasium.Env (a batch of one) or a gymnasium.vector.VectorEnv (a batch of
    num_envs) as a robot. After an env's episode ends (terminated or truncated) it is done:
    a single env is no longer stepped; a vector env is (its autoreset is ignored), and
    `done()` stays True for it. `success()` is True for an env whose info["is_success"] was
    True at some step of its episode.

    Observations: see `GymObsMap` (state_key / env_state_key / image_keys), or `obs_fn`
    (the raw observation -> the policy's observation, unbatched for a single env).
    """

    def __init__(
        self,
        env: Any,
        action_space: ActionSpace,
        *,
        state_key: str | None = None,
        env_state_key: str | Sequence[str] | None = None,
        image_keys: Mapping[str, str] | None = None,
        obs_fn: Callable[[Any], dict[str, np.ndarray]] | None = None,
        task: str | None = None,
        success_fn: Callable[[Mapping[str, Any]], Any] | None = None,
        metric_fn: Callable[[Mapping[str, Any]], Any] | None = None,
    ):
        """success_fn: info dict of a step (a vector env's batched info) -> success, a bool
        or [num_envs] bools; None: info["is_success"]. metric_fn: info dict -> a float or
        [num_envs] floats, the user's metric; `metric` keeps each env's value at the last
        step of its episode."""
        self.env = env
        self._success_fn = success_fn
        self._metric_fn = metric_fn
        self._space = action_space
        self.vector = hasattr(env, "num_envs") and hasattr(env, "single_action_space")
        self._n = int(env.num_envs) if self.vector else 1
        obs_map = GymObsMap(state_key, env_state_key, image_keys)
        self._obs_fn = obs_fn or (lambda o: obs_map(o, self.vector))
        self.task = task
        self._obs: Any = None
        self._done = np.zeros(self._n, dtype=bool)
        self._success = np.zeros(self._n, dtype=bool)
        self.rewards = np.zeros(self._n)
        self.last_info: dict = {}
        self.success_reported = success_fn is not None
        """Whether success means anything: a success_fn, or an info that held is_success."""
        self.metric: np.ndarray = np.full(self._n, np.nan)
        """Per env: metric_fn at the last step of its episode (nan: no step, or no metric_fn)."""

    @property
    def num_envs(self) -> int:
        return self._n

    @property
    def action_space(self) -> ActionSpace:
        return self._space

    @property
    def total_reward(self) -> float:
        """The episode's return (the sum over envs for a vector env)."""
        return float(self.rewards.sum())

    def reset(self, seed: int | None = None) -> None:
        self._obs, self.last_info = self.env.reset(seed=seed)
        self._done[:] = False
        self._success[:] = False
        self.rewards[:] = 0.0
        self.metric[:] = np.nan
        self._note_success(self.last_info, ~self._done)

    def get_observation(self) -> dict[str, Any]:
        if self._obs is None:
            raise RuntimeError("GymRobot.get_observation() before reset()")
        conv = self._obs_fn(self._obs)
        out: dict[str, Any] = {
            k: np.asarray(v) if self.vector else np.asarray(v)[None] for k, v in conv.items()
        }
        if self.task is not None:
            out[features.TASK] = [self.task] * self._n
        return out

    def _note_success(self, info: Mapping[str, Any], active: np.ndarray) -> None:
        if self._success_fn is not None:
            self._success |= (
                np.broadcast_to(
                    np.asarray(self._success_fn(info), dtype=bool).reshape(-1), (self._n,)
                )
                & active
            )
            return
        ended: np.ndarray = np.zeros(self._n, dtype=bool)
        final = info.get("final_info")
        if "is_success" in info or (isinstance(final, Mapping) and "is_success" in final):
            self.success_reported = True
        if isinstance(final, Mapping) and "is_success" in final:
            # a vector env that autoresets in the same step (LeRobot's make_env): an ending
            # env's last info is under final_info, its entry of info is the reset's
            ended = np.broadcast_to(
                np.asarray(info.get("_final_info", True), dtype=bool).reshape(-1), (self._n,)
            )
            flag = np.asarray(final["is_success"], dtype=bool).reshape(-1)
            if "_is_success" in final:
                flag = flag & np.asarray(final["_is_success"], dtype=bool).reshape(-1)
            self._success |= np.broadcast_to(flag, (self._n,)) & ended & active
        if "is_success" not in info:
            return
        flag = np.asarray(info["is_success"], dtype=bool).reshape(-1)
        if "_is_success" in info:  # a vector env's mask of envs that reported it
            flag = flag & np.asarray(info["_is_success"], dtype=bool).reshape(-1)
        self._success |= np.broadcast_to(flag, (self._n,)) & active & ~ended

    def send_action(self, action: np.ndarray) -> None:
        if self._done.all():
            return
        a = np.asarray(action).astype(np.float32)
        active = ~self._done
        if self.vector:
            self._obs, reward, terminated, truncated, self.last_info = self.env.step(a)
        else:
            self._obs, reward, terminated, truncated, self.last_info = self.env.step(a[0])
        self.rewards += np.where(active, np.asarray(reward, dtype=np.float64).reshape(-1), 0.0)
        self._note_success(self.last_info, active)
        if self._metric_fn is not None:
            value = np.asarray(self._metric_fn(self.last_info), dtype=np.float64).reshape(-1)
            self.metric = np.where(active, np.broadcast_to(value, (self._n,)), self.metric)
        self._done |= np.asarray(terminated, dtype=bool).reshape(-1) | np.asarray(
            truncated, dtype=bool
        ).reshape(-1)

    def done(self) -> np.ndarray:
        return self._done.copy()

    def success(self) -> np.ndarray:
        return self._success.copy()


class LeRobotRobot:
    """A connected LeRobot `Robot` (lerobot.robots.Robot) as a batch-of-one robot.

    State: the float-valued observation features, in order (e.g. "shoulder_pan.pos", ...).
    Cameras: the (H, W, C)-shaped observation features, under observation.images.<name>.
    Actions: the action features in order; absolute joint targets by default, and each
    action feature drives the observation feature of the same name. A delta dimension is
    sent as an absolute target (the last observed state of the dimension it drives plus the
    delta): LeRobot robots take position targets.

    rename_map: observation keys as produced here -> the keys the policy reads (LeRobot's
    ``--rename_map``, e.g. ``{"observation.images.top": "observation.images.camera1"}``).
    max_frame_reuse: None: a missing camera frame raises. n >= 0: a missing frame (key
    absent or None) or a stale one (the very array object of the previous read, what a
    camera thread without a new frame hands back) is replaced by the last good frame for up
    to n consecutive reads (`reused_frames`); past that the last frame is still returned,
    `cameras_ok` is False and `frames_out` counts the reads, so the caller can hold. A read
    that raises TimeoutError (how LeRobot's cameras report a missing or too old frame, which
    fails the whole `get_observation`) counts as a miss of every camera, and the state of the
    previous read is reused with the frames.
    """

    def __init__(
        self,
        robot: Any,
        *,
        task: str | None = None,
        action_space: ActionSpace | None = None,
        rename_map: Mapping[str, str] | None = None,
        max_frame_reuse: int | None = None,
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
            action_space = self.default_action_space(self.state_keys, self.action_keys)
        if action_space.action_dim != len(self.action_keys):
            raise ValueError(
                f"action space has {action_space.action_dim} dims, robot has {len(self.action_keys)} action features"
            )
        driven = {src: j for j, src in enumerate(action_space.state_source) if src is not None}
        undriven = [
            self.action_keys[i]
            for i, kind in enumerate(action_space.kinds)
            if kind == "delta" and i not in driven
        ]
        if undriven:
            raise ValueError(
                f"delta action dims {undriven} drive no state dim: they cannot be sent as "
                "absolute targets to a LeRobot robot"
            )
        self._driven = driven
        self._space = action_space
        self.task = task
        self.rename_map = dict(rename_map or {})
        if max_frame_reuse is not None and max_frame_reuse < 0:
            raise ValueError(f"max_frame_reuse must be >= 0 or None, got {max_frame_reuse}")
        self.max_frame_reuse = max_frame_reuse
        self._last_frames: dict[str, Any] = {}
        self._last_raw: dict[str, Any] = {}
        self._misses = dict.fromkeys(self.camera_keys, 0)
        self._last_state: np.ndarray | None = None
        self.reused_frames = 0
        """Reads at which a missing / stale frame was replaced by the last good one."""
        self.frames_out = 0
        """Reads at which a camera had been out for longer than `max_frame_reuse` reads."""

    @staticmethod
    def default_action_space(state_keys: list[str], action_keys: list[str]) -> ActionSpace:
        """Absolute targets; each action feature drives the state feature of the same name."""
        src = tuple(action_keys.index(k) if k in action_keys else None for k in state_keys)
        return ActionSpace(
            kinds=tuple("absolute" for _ in action_keys),
            state_dim=len(state_keys),
            state_source=src,
        )

    @staticmethod
    def rate_limited(space: ActionSpace, robot_config: Any, action_keys: list[str]) -> ActionSpace:
        """`space` with the robot config's ``max_relative_target`` (LeRobot's arms: a number
        for every motor, or {motor: limit}) as the max_step of its absolute dims, so the
        roll-forward clamps each step as the robot does; unchanged when the space sets
        max_step itself or the robot has no limit."""
        limit = getattr(robot_config, "max_relative_target", None)
        if limit is None or space.max_step is not None or len(action_keys) != space.action_dim:
            return space
        if isinstance(limit, Mapping):
            per = [limit.get(k.removesuffix(".pos"), limit.get(k)) for k in action_keys]
        else:
            per = [limit] * len(action_keys)
        steps = tuple(
            float(v) if v is not None and kind == "absolute" else math.inf
            for v, kind in zip(per, space.kinds, strict=True)
        )
        if all(math.isinf(v) for v in steps):
            return space
        return space.with_units(max_step=steps)

    @property
    def num_envs(self) -> int:
        return 1

    @property
    def action_space(self) -> ActionSpace:
        return self._space

    @property
    def cameras_ok(self) -> bool:
        """False while a camera has been out for longer than `max_frame_reuse` reads."""
        limit = self.max_frame_reuse
        return limit is None or all(n <= limit for n in self._misses.values())

    def reset(self, seed: int | None = None) -> None:
        if not self.robot.is_connected:
            self.robot.connect()

    def _frame(self, key: str, raw: Mapping[str, Any]) -> Any:
        frame = raw.get(key)
        bad = frame is None or (frame is self._last_raw.get(key))
        if frame is not None:
            self._last_raw[key] = frame
        if not bad:
            self._misses[key] = 0
            self._last_frames[key] = frame
            return frame
        if self.max_frame_reuse is None or key not in self._last_frames:
            what = "no" if frame is None else "a stale"
            raise KeyError(f"robot observation has {what} frame for camera {key!r}")
        self._misses[key] += 1
        if self._misses[key] <= self.max_frame_reuse:
            self.reused_frames += 1
        return self._last_frames[key]

    def _read(self) -> tuple[Mapping[str, Any], np.ndarray]:
        try:
            raw = self.robot.get_observation()
        except TimeoutError:
            if self.max_frame_reuse is None or self._last_state is None:
                raise
            return {}, self._last_state  # every camera misses; the last state is kept
        missing = [k for k in self.state_keys if k not in raw]
        if missing:
            raise KeyError(f"robot observation is missing {missing}")
        return raw, np.array([[float(raw[k]) for k in self.state_keys]])

    def get_observation(self) -> dict[str, Any]:
        raw, state = self._read()
        self._last_state = state
        out: dict[str, Any] = {features.STATE: state}
        for k in self.camera_keys:
            out[features.IMAGES_PREFIX + k] = np.asarray(self._frame(k, raw))[None]
        if not self.cameras_ok:
            self.frames_out += 1
        if self.task is not None:
            out[features.TASK] = [self.task]
        if self.rename_map:
            out = {self.rename_map.get(k, k): v for k, v in out.items()}
        return out

    def targets(self, action: np.ndarray) -> dict[str, float]:
        """The action feature dict sent for `action` [1, A] (delta dims made absolute)."""
        a = np.array(action, dtype=np.float64)[0]
        if self._driven and self._space.delta_mask.any():
            if self._last_state is None:
                raise RuntimeError("a delta action before any observation was read")
            for i in np.flatnonzero(self._space.delta_mask):
                a[i] += self._last_state[0, self._driven[int(i)]]
        return {k: float(v) for k, v in zip(self.action_keys, a, strict=True)}

    def send_action(self, action: np.ndarray) -> None:
        self.robot.send_action(self.targets(action))
