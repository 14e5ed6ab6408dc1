"""A synthetic reaching dataset: in-memory trajectories with images, for tests, configs and demos.

A point moves toward one of two colored targets (which one is named in the task); the
image shows both targets and the point; actions are absolute next positions, so the
recorded state lags the command by one step (the case `state_from="action"` is for).
"""

from __future__ import annotations

import numpy as np

from vlash.data.offsets import Trajectory

_COLORS = {"red": (1.0, 0.1, 0.1), "blue": (0.1, 0.2, 1.0)}


def _draw(pos: np.ndarray, targets: np.ndarray, size: int) -> np.ndarray:
    """pos [T, 2], targets [2, 2] in [-1, 1] -> images [T, 3, size, size] float32 in [0, 1]."""
    img = np.zeros((len(pos), 3, size, size), dtype=np.float32)

    def px(p: np.ndarray) -> np.ndarray:
        return np.clip(((p + 1) / 2 * (size - 1)).round().astype(int), 1, size - 2)

    for (_name, rgb), tgt in zip(_COLORS.items(), targets, strict=True):
        r, c = px(tgt)
        img[:, :, r - 1 : r + 2, c - 1 : c + 2] = np.asarray(rgb, dtype=np.float32)[
            None, :, None, None
        ]
    rc = px(pos)
    img[np.arange(len(pos)), :, rc[:, 0], rc[:, 1]] = 1.0
    return img


def reaching_trajectories(
    num_episodes: int = 16,
    length: int = 24,
    image_size: int = 32,
    seed: int = 0,
    gain: float = 0.25,
) -> list[Trajectory]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(num_episodes):
        targets = rng.uniform(-0.8, 0.8, size=(2, 2))
        k = int(rng.integers(0, 2))
        pos = np.empty((length, 2))
        pos[0] = rng.uniform(-0.9, 0.9, size=2)
        action = np.empty((length, 2))
        for t in range(length):
            action[t] = pos[t] + gain * (targets[k] - pos[t]) + rng.normal(0, 0.01, size=2)
            if t + 1 < length:
                pos[t + 1] = action[t]
        name = list(_COLORS)[k]
        images = {"observation.images.top": _draw(pos, targets, image_size)}
        out.append(
            Trajectory(
                pos.astype(np.float32),
                action.astype(np.float32),
                f"reach the {name} target",
                images,
            )
        )
    return out
