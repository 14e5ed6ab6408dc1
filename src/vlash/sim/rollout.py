"""Run a chunk policy on a batched task with a simple simulated observation delay.

This is a small evaluation loop for experts and tests, not the deployment engine
(`vlash.runtime`): a new chunk is planned every `execute` ticks from an observation
`delay` ticks old, and executed in one of two ways:

    naive:   state and world are both `delay` ticks old; the first `delay` actions of the
             chunk are already in the past, so ticks execute chunk[delay : delay+execute].
    aligned: the world is `delay` ticks old, the robot state is the current one (what
             roll-forward gives), and ticks execute chunk[0 : execute].
"""

from __future__ import annotations

from collections import deque
from typing import Literal

import numpy as np

from vlash.core import features as _features
from vlash.policies.base import ChunkPolicy
from vlash.sim.tasks.base import ArmTask

Alignment = Literal["naive", "aligned"]


def run_episode(
    task: ArmTask,
    policy: ChunkPolicy,
    *,
    delay: int = 0,
    execute: int = 1,
    alignment: Alignment = "naive",
    seed: int | None = None,
) -> np.ndarray:
    """Reset `task`, run until every env is done, return success [B] bool."""
    first = delay if alignment == "naive" else 0
    if first + execute > policy.horizon:
        raise ValueError(f"delay {delay} + execute {execute} exceeds the horizon {policy.horizon}")
    task.reset(seed)
    history: deque[dict] = deque(maxlen=delay + 1)
    chunk = None
    tick = 0
    while not task.done().all():
        obs = task.get_observation()
        history.append(obs)
        if tick % execute == 0:
            seen = dict(history[0])
            if alignment == "aligned":
                seen[_features.STATE] = obs[_features.STATE]
            chunk = policy.infer(seen)
        task.send_action(chunk[:, first + tick % execute])
        tick += 1
    return task.success()
