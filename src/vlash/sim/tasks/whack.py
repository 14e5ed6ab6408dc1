"""Whack-a-mole: touch each mole while it is up; moles pop up at random times and holes.

Five holes on an arc in the vertical plane. After a random wait a mole pops up in a random
hole (never the previous one) and vanishes after a short random time; touching it with the
end effector while it is up is a hit. Success = every mole of the episode hit. The up time
barely covers the longest move, so a late start (an old observation) misses far moles.
The disturbance knob blends a fixed left-to-right schedule (0) into random holes (1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlash.sim import arm as _arm
from vlash.sim.tasks import base as _base


@dataclass(frozen=True)
class WhackConfig(_base.TaskConfig):
    episode_steps: int = 130
    home: tuple[float, float] = (0.0, 0.5)
    view: tuple[float, float, float, float] = (-1.0, 1.0, -0.2, 1.0)
    hole_radius: float = 0.7
    hole_angles_deg: tuple[float, ...] = (15.0, 52.5, 90.0, 127.5, 165.0)
    hit_radius: float = 0.08
    num_moles: int = 5
    wait: tuple[float, float] = (0.15, 0.45)
    """Seconds between one mole going down and the next popping up."""
    up_time: tuple[float, float] = (0.6, 0.8)
    """Seconds a mole stays up."""

    @property
    def holes(self) -> np.ndarray:
        a = np.deg2rad(np.asarray(self.hole_angles_deg))
        return self.hole_radius * np.stack([np.cos(a), np.sin(a)], -1)


class WhackAMole(_base.ArmTask):
    name = "whack_a_mole"
    instruction = "whack the moles"
    env_state_dim = 3
    config_cls = WhackConfig
    config: WhackConfig

    def _reset_world(self) -> None:
        n = self.num_envs
        self.hole = np.full(n, -1)
        self.up = np.zeros(n, dtype=bool)
        self.timer = self._draw(self.config.wait, n)  # seconds until the next change
        self.spawned = np.zeros(n, dtype=int)
        self.hits = np.zeros(n, dtype=int)

    def _draw(self, span: tuple[float, float], n: int) -> np.ndarray:
        lo, hi = span
        mid = 0.5 * (lo + hi)
        jitter = min(self.disturbance, 1.0)
        return mid + jitter * self.rng.uniform(lo - mid, hi - mid, n)

    def _pop(self, mask: np.ndarray) -> None:
        n, n_holes = self.num_envs, len(self.config.hole_angles_deg)
        random_hole = (self.hole + 1 + self.rng.integers(0, n_holes - 1, n)) % n_holes
        sequential = (self.hole + 1) % n_holes
        pick = self.rng.random(n) < min(self.disturbance, 1.0)
        up_time = self._draw(self.config.up_time, n)
        self.hole[mask] = np.where(pick, random_hole, sequential)[mask]
        self.up[mask] = True
        self.timer[mask] = up_time[mask]
        self.spawned[mask] += 1

    def _world_state(self) -> np.ndarray:
        pos = self.config.holes[np.maximum(self.hole, 0)] * self.up[:, None]
        return np.concatenate([self.up[:, None].astype(np.float64), pos], axis=-1)

    def _event(self, mask: np.ndarray) -> None:
        """Pop a mole now (or move the one that is up to another hole)."""
        mask = mask & (self.spawned < self.config.num_moles) | (mask & self.up)
        self.spawned[mask & self.up] -= 1
        self._pop(mask)

    def _step_world(self, q_old: np.ndarray, q_new: np.ndarray, active: np.ndarray) -> None:
        cfg = self.config
        ee0 = _arm.end_effector(cfg.arm, q_old)
        ee1 = _arm.end_effector(cfg.arm, q_new)
        mole = cfg.holes[np.maximum(self.hole, 0)]
        dist, _ = _base.swept_distance(ee0, ee1, mole, mole)
        hit = active & self.up & (dist < cfg.hit_radius)
        self.hits += hit
        self.timer -= cfg.dt
        gone = active & self.up & (hit | (self.timer <= 0))
        self.up[gone] = False
        self.timer[gone] = self._draw(cfg.wait, self.num_envs)[gone]
        self._finish(gone & ~hit, False)  # a mole got away
        self._finish(gone & (self.spawned >= cfg.num_moles), True)
        pop = active & ~self.up & ~self._done & (self.timer <= 0)
        self._pop(pop)

    def _timeout_success(self) -> np.ndarray:
        return self.hits >= self.config.num_moles

    def _draw_world(self, canvas) -> None:
        n = self.num_envs
        for hole in self.config.holes:
            canvas.disks(np.tile(hole, (n, 1)), 0.05, (150, 120, 90))
        mole = self.config.holes[np.maximum(self.hole, 0)]
        canvas.disks(mole, 0.07, (120, 70, 20), visible=self.up)


class WhackExpert(_base.ScriptedExpert):
    """Go to the mole that is up; otherwise wait at home (the arc's centre, inside it)."""

    config: WhackConfig

    def ee_goals(self, q0: np.ndarray, world: np.ndarray) -> np.ndarray:
        up = world[:, 0] > 0.5
        goal = np.where(up[:, None], world[:, 1:3], np.asarray(self.config.home))
        return np.repeat(goal[:, None], self.horizon, axis=1)
