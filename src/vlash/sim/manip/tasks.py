"""Batched MuJoCo manipulation tasks: pick-and-place, stacking and sorting.

B environments share one MjModel and step in lockstep, one MjData each. A tick is
`substeps` physics steps at 1 / (fps * substeps) s; the robot state, the world vector and
(with `render`) the front camera image are read after it. Finished environments freeze, so
`success()` is final once `done()` is set, and `completion_ticks()` says when each ended.

Actions [B, 6] (the SO-101 setting): five arm joint targets (absolute radians; "delta":
added to the measured joint positions) and the gripper, a discrete dimension (< 0.5 open,
>= 0.5 closed; `ActionSpace` kind "discrete", so quantization never sums or interpolates
it). The servos are position controllers with a speed limit: each tick the commanded target
moves at most `max_joint_velocity * dt` toward the action (a jump in the targets is executed
as a fast move, not teleported). State [B, 6]: the five joint positions and the gripper's
closure (0 open .. 1 fully closed). The closure is measured, not commanded (about 0.5 on a
cube, 1 on nothing), so the action space maps no action to it (`state_source` None): the
roll-forward keeps the measured closure instead of handing the policy the 0/1 command.

Observation keys (LeRobot's): ``observation.state``, ``observation.environment_state``
(per cube x, y, z, yaw, then per pad x, y: what the scripted expert reads), ``task`` (the
instruction: which cube, which pad), ``observation.images.front`` [B, S, S, 3] uint8.
"""

from __future__ import annotations

import abc
import os
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vlash.core import features as _features
from vlash.core.action_space import ActionSpace
from vlash.sim.manip import ik as _ik
from vlash.sim.manip import scene as _scene

ActionKind = Literal["delta", "absolute"]
IMAGE_KEY = _features.IMAGES_PREFIX + "front"
GRIPPER = 5
"""Index of the gripper in actions and states."""
HOME_TCP = (0.12, 0.0, 0.13)
WORKSPACE = ((0.14, 0.24), (-0.07, 0.07))
"""(x range, y range) the cubes are drawn in (m)."""
RELEASED = 0.6
"""The gripper counts as open (the cube released) at closure below this."""


def action_space(action_kind: ActionKind = "absolute") -> ActionSpace:
    """Five arm joints (`action_kind`) plus the discrete gripper command. State dims 0-4 are
    driven by action dims 0-4; the gripper's state (its measured closure) by none."""
    base = ActionSpace.uniform(action_kind, 6, discrete=(GRIPPER,))
    source = tuple(None if j == GRIPPER else src for j, src in enumerate(base.state_source))
    return ActionSpace(kinds=base.kinds, state_dim=6, state_source=source)


@dataclass(frozen=True)
class ManipConfig:
    """Settings every manipulation task shares."""

    fps: int = 20
    substeps: int = 10
    episode_steps: int = 200
    """10 s at 20 Hz; the scripted expert needs about 4-5 s per pick."""
    max_joint_velocity: float = 4.0
    """rad/s, each servo's speed limit (an SO-101 STS3215 does about 4.7 unloaded)."""
    image_size: int = 64
    render: bool = True
    home_noise: float = 0.01
    """Uniform noise on the home TCP position (m)."""

    @property
    def dt(self) -> float:
        return 1.0 / self.fps


class ManipTask(abc.ABC):
    """A batch of manipulation envs (implements vlash.runtime.interfaces.Robot, Episodic)."""

    name: str = ""
    cubes: tuple[str, ...] = ("red",)
    pads: tuple[str, ...] = ("green",)

    def __init__(
        self,
        num_envs: int,
        action_kind: ActionKind = "absolute",
        seed: int = 0,
        config: ManipConfig | None = None,
    ) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless by default; read at import
        import mujoco

        if action_kind not in ("delta", "absolute"):
            raise ValueError(f"action_kind must be 'delta' or 'absolute', got {action_kind!r}")
        self._mj = mujoco
        self.config = config if config is not None else ManipConfig()
        self.action_kind: ActionKind = action_kind
        self._num_envs = int(num_envs)
        self._seed = seed
        spec = _scene.SceneSpec(
            cubes=self.cubes,
            pads=self.pads,
            image_size=self.config.image_size,
            timestep=self.config.dt / self.config.substeps,
        )
        self.model = mujoco.MjModel.from_xml_string(_scene.scene_xml(spec))
        self.data = [mujoco.MjData(self.model) for _ in range(self._num_envs)]
        self._arm_qpos = np.array([self.model.joint(j).qposadr[0] for j in _scene.ARM_JOINTS])
        self._finger_qpos = int(self.model.joint("finger_l").qposadr[0])
        self._cube_qpos = [int(self.model.joint(f"cube_{c}").qposadr[0]) for c in self.cubes]
        self._cube_qvel = [int(self.model.joint(f"cube_{c}").dofadr[0]) for c in self.cubes]
        self._pad_mocap = [
            int(self.model.body(f"pad_{i}").mocapid[0]) for i in range(len(self.pads))
        ]
        self._renderer: Any = None
        self._action_space = action_space(action_kind)
        self.reset(seed)

    # ---- Robot protocol -------------------------------------------------------------
    @property
    def num_envs(self) -> int:
        return self._num_envs

    @property
    def action_space(self) -> ActionSpace:
        return self._action_space

    @property
    def fps(self) -> int:
        return self.config.fps

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self._seed = seed
        self.rng = np.random.default_rng(self._seed)
        n, cfg = self._num_envs, self.config
        home = np.asarray(HOME_TCP) + cfg.home_noise * self.rng.uniform(-1, 1, (n, 3))
        q_home = _ik.inverse_kinematics(home, 0.0)
        self.t = 0
        self._done = np.zeros(n, dtype=bool)
        self._success = np.zeros(n, dtype=bool)
        self._ticks = np.full(n, -1, dtype=np.int64)
        self.instructions: list[str] = [""] * n
        self._layout_episodes()
        for b, d in enumerate(self.data):
            self._mj.mj_resetData(self.model, d)
            d.qpos[self._arm_qpos] = q_home[b]
            d.ctrl[:5] = q_home[b]
            d.ctrl[GRIPPER] = _scene.FINGER_OPEN
            d.qpos[self._finger_qpos] = _scene.FINGER_OPEN
            d.qpos[self._finger_qpos + 1] = _scene.FINGER_OPEN
            for k, adr in enumerate(self._cube_qpos):
                x, y, yaw = self.cube_init[b, k]
                d.qpos[adr : adr + 3] = (x, y, _scene.CUBE_HALF)
                d.qpos[adr + 3 : adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
            for k, mid in enumerate(self._pad_mocap):
                d.mocap_pos[mid] = (*self.pad_xy[b, k], 0.001)
            self._mj.mj_forward(self.model, d)
        self._ctrl = np.array([d.ctrl[:5].copy() for d in self.data])

    def get_observation(self) -> dict[str, Any]:
        obs: dict[str, Any] = {
            _features.STATE: self.state(),
            _features.ENV_STATE: self.world_state(),
            _features.TASK: list(self.instructions),
        }
        if self.config.render:
            obs[IMAGE_KEY] = self.render()
        return obs

    def send_action(self, action: np.ndarray) -> None:
        cfg = self.config
        action = np.asarray(action, dtype=np.float64).reshape(self._num_envs, 6)
        q = self.state()[:, :5]
        target = action[:, :5] if self.action_kind == "absolute" else q + action[:, :5]
        step = cfg.max_joint_velocity * cfg.dt
        self._ctrl = self._ctrl + np.clip(target - self._ctrl, -step, step)
        grip = np.where(action[:, GRIPPER] >= 0.5, 0.0, _scene.FINGER_OPEN)
        for b, d in enumerate(self.data):
            if self._done[b]:
                continue
            d.ctrl[:5] = self._ctrl[b]
            d.ctrl[GRIPPER] = grip[b]
            self._mj.mj_step(self.model, d, nstep=cfg.substeps)
        self.t += 1
        ok = self._check_success() & ~self._done
        self._success |= ok
        self._ticks[ok] = self.t
        self._done |= ok
        if self.t >= cfg.episode_steps:
            self._ticks[~self._done] = self.t
            self._done[:] = True

    # ---- Episodic / metrics -------------------------------------------------------------
    def done(self) -> np.ndarray:
        return self._done.copy()

    def success(self) -> np.ndarray:
        return self._success.copy()

    def completion_ticks(self) -> np.ndarray:
        """[B] the tick each env ended at (success or timeout); -1 while running."""
        return self._ticks.copy()

    # ---- reading the simulation ---------------------------------------------------------
    def state(self) -> np.ndarray:
        """[B, 6] joint positions and gripper closure."""
        out = np.empty((self._num_envs, 6))
        for b, d in enumerate(self.data):
            out[b, :5] = d.qpos[self._arm_qpos]
            out[b, GRIPPER] = 1.0 - d.qpos[self._finger_qpos] / _scene.FINGER_OPEN
        return out

    def cube_poses(self) -> np.ndarray:
        """[B, cubes, 4] x, y, z, yaw of every cube."""
        out = np.empty((self._num_envs, len(self.cubes), 4))
        for b, d in enumerate(self.data):
            for k, adr in enumerate(self._cube_qpos):
                w, x, y, z = d.qpos[adr + 3 : adr + 7]
                out[b, k, :3] = d.qpos[adr : adr + 3]
                out[b, k, 3] = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return out

    def cube_speeds(self) -> np.ndarray:
        """[B, cubes] linear speed of every cube (m/s)."""
        return np.array(
            [[np.linalg.norm(d.qvel[a : a + 3]) for a in self._cube_qvel] for d in self.data]
        )

    def tcp(self) -> np.ndarray:
        """[B, 3] tool centre point now."""
        return np.array([d.site("tcp").xpos.copy() for d in self.data])

    def world_state(self) -> np.ndarray:
        """[B, 4 * cubes + 2 * pads]: what the expert reads about the world."""
        return np.hstack(
            [self.cube_poses().reshape(self._num_envs, -1), self.pad_xy.reshape(self._num_envs, -1)]
        )

    def render(self) -> np.ndarray:
        """[B, S, S, 3] uint8 from the front camera (headless: MUJOCO_GL=egl)."""
        if self._renderer is None:
            s = self.config.image_size
            self._renderer = self._mj.Renderer(self.model, s, s)
        out = np.empty(
            (self._num_envs, self.config.image_size, self.config.image_size, 3), np.uint8
        )
        for b, d in enumerate(self.data):
            self._renderer.update_scene(d, camera="front")
            out[b] = self._renderer.render()
        return out

    def close(self) -> None:
        """Free the renderer's GL context (call before the interpreter exits)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---- success rules ------------------------------------------------------------------
    def _released(self) -> np.ndarray:
        return self.state()[:, GRIPPER] < RELEASED

    def _on_pad(self, cube: np.ndarray, pad: np.ndarray) -> np.ndarray:
        """cube [B] index, pad [B] index -> [B] the cube rests inside the pad's square."""
        poses = self.cube_poses()
        rows = np.arange(self._num_envs)
        c = poses[rows, cube]
        p = self.pad_xy[rows, pad]
        inside = np.all(np.abs(c[:, :2] - p) < _scene.PAD_HALF, axis=1)
        resting = (c[:, 2] < _scene.CUBE_HALF + 0.004) & (self.cube_speeds()[rows, cube] < 0.05)
        return inside & resting & self._released()

    def _draw_xy(self, count: int, min_dist: float, avoid: np.ndarray | None = None) -> np.ndarray:
        """[B, count, 3] x, y, yaw of `count` cubes per env, at least `min_dist` apart (and
        from the points `avoid` [B, m, 2])."""
        n = self._num_envs
        (x0, x1), (y0, y1) = WORKSPACE
        out = np.zeros((n, count, 3))
        for b in range(n):
            placed: list[np.ndarray] = [] if avoid is None else list(avoid[b])
            for k in range(count):
                for _ in range(1000):
                    p = np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)])
                    if all(np.linalg.norm(p - o) >= min_dist for o in placed):
                        break
                placed.append(p)
                out[b, k] = (*p, self.rng.uniform(-0.6, 0.6))
        return out

    # ---- what each task defines ---------------------------------------------------------
    @abc.abstractmethod
    def _layout_episodes(self) -> None:
        """Draw every env's cube_init [B, cubes, 3] (x, y, yaw), pad_xy [B, pads, 2],
        instructions, and the expert's plan: pick [B] (cube index) and place_xy [B, 2]."""

    @abc.abstractmethod
    def _check_success(self) -> np.ndarray: ...

    def place_height(self) -> np.ndarray:
        """[B] TCP height at which the picked cube is released."""
        return np.full(self._num_envs, _scene.CUBE_HALF + 0.006)

    def place_target(self) -> np.ndarray:
        """[B, 2] where the picked cube goes (read live: stacking follows the bottom cube)."""
        return self.place_xy.copy()

    # set by _layout_episodes
    cube_init: np.ndarray
    pad_xy: np.ndarray
    pick: np.ndarray
    place_xy: np.ndarray


class PickPlace(ManipTask):
    """Put the red cube on the green pad (pad on a random side, cube anywhere else)."""

    name = "pick_place"
    cubes = ("red",)
    pads = ("green",)

    def _layout_episodes(self) -> None:
        n = self._num_envs
        side = self.rng.choice([-1.0, 1.0], n)
        self.pad_xy = np.stack(
            [self.rng.uniform(0.16, 0.22, n), side * self.rng.uniform(0.12, 0.14, n)], -1
        )[:, None]
        self.cube_init = self._draw_xy(1, 0.0)
        self.pick = np.zeros(n, dtype=int)
        self.place_xy = self.pad_xy[:, 0].copy()
        self.instructions = ["put the red cube on the green pad"] * n

    def _check_success(self) -> np.ndarray:
        zeros = np.zeros(self._num_envs, dtype=int)
        return self._on_pad(zeros, zeros)


class Stack(ManipTask):
    """Stack one cube on the other; the instruction says which goes on top."""

    name = "stack"
    cubes = ("red", "blue")
    pads = ()

    def _layout_episodes(self) -> None:
        n = self._num_envs
        self.pad_xy = np.zeros((n, 0, 2))
        self.cube_init = self._draw_xy(2, 0.07)
        self.pick = self.rng.integers(0, 2, n)
        self.place_xy = self.cube_init[np.arange(n), 1 - self.pick, :2].copy()
        self.instructions = [
            f"stack the {self.cubes[p]} cube on the {self.cubes[1 - p]} cube" for p in self.pick
        ]

    def place_target(self) -> np.ndarray:
        rows = np.arange(self._num_envs)
        return self.cube_poses()[rows, 1 - self.pick, :2]

    def place_height(self) -> np.ndarray:
        return np.full(self._num_envs, 3 * _scene.CUBE_HALF + 0.006)

    def _check_success(self) -> np.ndarray:
        rows = np.arange(self._num_envs)
        poses = self.cube_poses()
        top, bottom = poses[rows, self.pick], poses[rows, 1 - self.pick]
        aligned = np.all(np.abs(top[:, :2] - bottom[:, :2]) < 0.6 * 2 * _scene.CUBE_HALF, axis=1)
        stacked = (np.abs(top[:, 2] - 3 * _scene.CUBE_HALF) < 0.006) & (
            bottom[:, 2] < _scene.CUBE_HALF + 0.004
        )
        still = self.cube_speeds()[rows, self.pick] < 0.05
        return aligned & stacked & still & self._released()


class Sort(ManipTask):
    """Two cubes, two pads (left, right): the instruction names the cube and the pad."""

    name = "sort"
    cubes = ("red", "blue")
    pads = ("yellow", "white")
    SIDES = ("left", "right")

    def _layout_episodes(self) -> None:
        n = self._num_envs
        x = self.rng.uniform(0.17, 0.21, (n, 1))
        self.pad_xy = np.stack(
            [np.hstack([x, x]), np.tile([0.13, -0.13], (n, 1))], -1
        )  # pad 0 on the left (+y, the robot's left), pad 1 on the right
        self.cube_init = self._draw_xy(2, 0.06)
        self.pick = self.rng.integers(0, 2, n)
        self.target_pad = self.rng.integers(0, 2, n)
        self.place_xy = self.pad_xy[np.arange(n), self.target_pad].copy()
        self.instructions = [
            f"put the {self.cubes[c]} cube on the {self.SIDES[p]} pad"
            for c, p in zip(self.pick, self.target_pad, strict=True)
        ]

    def _check_success(self) -> np.ndarray:
        return self._on_pad(self.pick, self.target_pad)


TASKS: dict[str, type[ManipTask]] = {t.name: t for t in (PickPlace, Stack, Sort)}


def rendering_available() -> bool:
    """Whether MuJoCo can open an offscreen GL context here (EGL by default)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        renderer = mujoco.Renderer(model, 8, 8)
        renderer.close()
        return True
    except Exception:
        return False


def make_manip_task(
    name: str,
    num_envs: int,
    action_kind: ActionKind = "absolute",
    seed: int = 0,
    config: ManipConfig | None = None,
) -> ManipTask:
    """A batch of `num_envs` envs of manipulation task `name` (see TASKS)."""
    if name not in TASKS:
        raise ValueError(f"unknown manipulation task {name!r}; valid: {sorted(TASKS)}")
    return TASKS[name](num_envs, action_kind=action_kind, seed=seed, config=config)
