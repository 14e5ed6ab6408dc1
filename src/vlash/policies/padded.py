"""A chunk policy whose every call takes at least a given wall time.

The tiny CPU policies compute a chunk in milliseconds; padding each call to the latency of
a large VLA (e.g. 140 ms) makes chunks land several control ticks after their observation,
as on a real robot, while the real computation still runs inside the call.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from vlash.core.action_space import ActionSpace
from vlash.runtime.interfaces import ChunkPolicy, Observation, RTCGuidance


@dataclass(frozen=True)
class PaddedLatency:
    """Wraps a ChunkPolicy so each `infer` takes at least `min_s` seconds (wall clock)."""

    policy: ChunkPolicy
    min_s: float

    @property
    def horizon(self) -> int:
        return self.policy.horizon

    @property
    def action_space(self) -> ActionSpace:
        return self.policy.action_space

    @property
    def supports_rtc(self) -> bool:
        return self.policy.supports_rtc

    def infer(self, observation: Observation, rtc: RTCGuidance | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        chunk = self.policy.infer(observation, rtc)
        left = self.min_s - (time.perf_counter() - t0)
        if left > 0:
            time.sleep(left)
        return chunk
