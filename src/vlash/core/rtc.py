"""Real-time chunking (Black et al., 2025): the prefix weights of the frozen actions.

W over the H positions of the new chunk, for delay d and execution horizon s:
W_i = 1 for i < d (those actions execute before the chunk can take over);
for d <= i < H - s, c_i = (H-s-i)/(H-s-d+1) and W_i = c_i (e^{c_i} - 1)/(e - 1);
W_i = 0 for i >= H - s. Example H=8, d=2, s=2: [1, 1, .571, .287, .115, .026, 0, 0].
"""

from __future__ import annotations

import math

import numpy as np


def prefix_weights(horizon: int, delay: int, execution_horizon: int) -> np.ndarray:
    """[H] guidance weights for the previous chunk's actions aligned to the new chunk."""
    h, d, s = int(horizon), int(delay), int(execution_horizon)
    if not (0 <= d <= h and 0 <= s <= h):
        raise ValueError(f"need 0 <= d, s <= H; got H={h}, d={d}, s={s}")
    w = np.zeros(h, dtype=np.float64)
    w[:d] = 1.0
    for i in range(d, h - s):
        c = (h - s - i) / (h - s - d + 1)
        w[i] = c * (math.exp(c) - 1) / (math.e - 1)
    return w
