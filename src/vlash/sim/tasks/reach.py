"""Reach-jump: hold the end effector on a drifting target that jumps at random times.

Vertical plane. The target drifts (its velocity is an Ornstein-Uhlenbeck process, bounced
inside the arm's workspace) and teleports to a random place at random times (a Poisson
process). A target is collected after the end effector stays within tolerance of it for
`hold_steps` consecutive ticks; the next one appears elsewhere at once. Success = collect
`num_targets` within the episode. Lag (an old observation) costs tracking error and time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlash.sim import arm as _arm
from vlash.sim.tasks import base as _base


@dataclass(frozen=True)
class ReachConfig(_base.TaskConfig):
    episode_steps: int = 100
    home: tuple[float, float] = (0.0, 0.5)
    view: tuple[float, float, float, float] = (-1.0, 1.0, -0.2, 1.0)
    radius_range: tuple[float, float] = (0.35, 0.8)
    min_height: float = 0.1
    tolerance: float = 0.07
    hold_steps: int = 6
    num_targets: int = 4
    drift_speed: float = 0.15
    """Stationary RMS speed of the drift per axis, m/s."""
    drift_time: float = 0.5
    """Correlation time of the drift velocity, s."""
    jump_rate: float = 0.5
    """Jumps per second at disturbance 1 (the disturbance knob scales the rate)."""


class ReachJump(_base.ArmTask):
    name = "reach_jump"
    instruction = "reach the target"
    env_state_dim = 4
    config_cls = ReachConfig
    config: ReachConfig

    def _sample_points(self, m: int) -> np.ndarray:
        cfg = self.config
        lo, hi = cfg.radius_range
        r = np.sqrt(self.rng.uniform(lo**2, hi**2, m))
        a0 = np.arcsin(np.clip(cfg.min_height / r, 0, 1))
        a = self.rng.uniform(a0, np.pi - a0)
        return np.stack([r * np.cos(a), r * np.sin(a)], -1)

    def _reset_world(self) -> None:
        n = self.num_envs
        self.target = self._sample_points(n)
        self.tvel = self.rng.normal(0, self.config.drift_speed, (n, 2)) * min(self.disturbance, 1.0)
        self.held: np.ndarray = np.zeros(n, dtype=int)
        self.collected = np.zeros(n, dtype=int)

    def _world_state(self) -> np.ndarray:
        return np.concatenate([self.target, self.tvel], axis=-1)

    def _event(self, mask: np.ndarray) -> None:
        """The target jumps to a random place."""
        self.target[mask] = self._sample_points(self.num_envs)[mask]
        self.held[mask] = 0

    def _step_world(self, q_old: np.ndarray, q_new: np.ndarray, active: np.ndarray) -> None:
        cfg, n = self.config, self.num_envs
        ee = _arm.end_effector(cfg.arm, q_new)
        near = np.linalg.norm(ee - self.target, axis=-1) < cfg.tolerance
        self.held = np.where(active & near, self.held + 1, 0)
        got = active & (self.held >= cfg.hold_steps)
        self.collected += got
        self._finish(got & (self.collected >= cfg.num_targets), True)
        respawn = got & ~self._done
        self.target[respawn] = self._sample_points(n)[respawn]
        self.held[got] = 0
        # Drift: OU velocity, reflected at the workspace boundary.
        k = cfg.dt / cfg.drift_time
        noise = (
            self.rng.normal(0, 1, (n, 2))
            * cfg.drift_speed
            * np.sqrt(2 * k)
            * min(self.disturbance, 1.0)
        )
        self.tvel = np.where(active[:, None], self.tvel * (1 - k) + noise, self.tvel)
        p = np.where(active[:, None], self.target + self.tvel * cfg.dt, self.target)
        r = np.linalg.norm(p, axis=-1, keepdims=True)
        radial = p / np.maximum(r, 1e-9)
        lo, hi = cfg.radius_range
        out = ((r > hi) & ((self.tvel * radial).sum(-1, keepdims=True) > 0)) | (
            (r < lo) & ((self.tvel * radial).sum(-1, keepdims=True) < 0)
        )
        vr = (self.tvel * radial).sum(-1, keepdims=True)
        self.tvel = np.where(out, self.tvel - 2 * vr * radial, self.tvel)
        low = (p[:, 1] < cfg.min_height) & (self.tvel[:, 1] < 0)
        self.tvel[low, 1] *= -1
        self.target = p
        jump = active & ~self._done
        jump &= _base.poisson_events(self.rng, cfg.jump_rate * self.disturbance, cfg.dt, n)
        self._event(jump)

    def _draw_world(self, canvas) -> None:
        canvas.disks(self.target, self.config.tolerance, (220, 40, 40))


class ReachExpert(_base.ScriptedExpert):
    """Head for where the target will be (constant-velocity prediction) each tick."""

    config: ReachConfig

    def ee_goals(self, q0: np.ndarray, world: np.ndarray) -> np.ndarray:
        ticks = np.arange(1, self.horizon + 1) + self.lead
        tau = ticks * self.config.dt
        return world[:, None, :2] + world[:, None, 2:] * tau[None, :, None]
